# yaml-language-server: $schema=../docs/schema/sequence.schema.json
# The same sequence as creep_dma_sequence.json, written as YAML (needs PyYAML).
rest_s: 30                # rest at zero force between runs [s]
stop_on_failure: true     # a run that aborts or fails cancels the rest
runs:
  - note: "preload: a short step to check the fibril is gripped and the force loop is tuned"
    protocol: {kind: step, preload_uN: 0.1, step_uN: 0.4, step_at_s: 2.0, duration_s: 6.0}
  - protocol: {kind: creep, preload_uN: 0.1, preload_s: 2.0, hold_uN: 0.5, ramp_s: 0.05, hold_s: 120, recovery_s: 60}
  - protocol: {kind: creep, preload_uN: 0.1, preload_s: 2.0, hold_uN: 1.0, ramp_s: 0.05, hold_s: 120, recovery_s: 60}
  - protocol: {kind: creep, preload_uN: 0.1, preload_s: 2.0, hold_uN: 1.5, ramp_s: 0.05, hold_s: 120, recovery_s: 60}
  - protocol:
      kind: dma
      mean_uN: 1.0
      amplitude_uN: 0.2
      frequencies_hz: [0.1, 0.3, 1, 3, 10]
      cycles: 10
      preload_s: 10
      rest_s: 5
    controller: {kind: 2dof-mec}
