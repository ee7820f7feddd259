"""Strain (extension) control on the realistic twin: it holds and ramps x_f = x_p − f/K_c, and keeps the loop's safety.

The truth is the twin's own fibril elongation (`FibrilPlant.elongation_m`, no sensor noise); the noise bound is
computed here from the twin's sensor parameters, not taken from the controller.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.loop import COL, ClosedLoop, Ring, StrainReference
from controller import Hold, Program, Ramp
from controller.safety import FORCE_LIMIT, OK, RUPTURE, LimitMonitor, RuptureDetector, SafetyLimits
from controller.strain import StrainController, StrainTuning
from hardware.sim.fibril_plant import FibrilPlant
from hardware.sim.twin import SensorParams, SimulatedRig, TwinParams, sample_twin_params

L0 = 50e-6
T = 1e-3


def _twin(seed: int = 1, noise: bool = True, **fibril: object) -> TwinParams:
    p = sample_twin_params(200e-9, L0, TwinParams(seed=seed), **fibril)
    if not noise:
        p = p.model_copy(update={"sensors": SensorParams(force_noise_n=0, force_lsb_n=0, position_noise_m=0, position_lsb_m=0)})
    return p


def _extension_sigma(s: SensorParams, kc: float) -> float:
    """σ of a reading of x_f = x_p − f/K_c: position and force noise (each with its ADC's uniform rounding, Δ²/12)."""
    var_x = s.position_noise_m ** 2 + s.position_lsb_m ** 2 / 12
    var_f = s.force_noise_n ** 2 + s.force_lsb_n ** 2 / 12
    return math.sqrt(var_x + var_f / kc ** 2)


def _run(p: TwinParams, program: Program, tuning: StrainTuning | None = None, monitor: LimitMonitor | None = None,
         rupture: RuptureDetector | None = None) -> tuple[np.ndarray, np.ndarray, ClosedLoop]:
    """Run `program` under strain control; returns the tick rows, the true extension error [m] per tick, the loop."""
    rig = SimulatedRig(p)
    rig.open()
    ctrl = StrainController(tuning or StrainTuning(), p.kc_n_per_m, L0, T, p.limits.x_min_m, p.limits.x_max_m, program)
    loop = ClosedLoop(rig, ctrl, program, Ring(program_ticks(program) + 10), StrainReference(L0, p.kc_n_per_m),
                      monitor, rupture)
    loop.start()
    plant = rig.plant
    assert isinstance(plant, FibrilPlant)
    ext, ref = [], []
    first = loop.ring.head
    for k in range(loop.n_ticks):
        code = loop.tick()
        # the extension reached at the end of tick k, against the program's reference over that tick
        ext.append(plant.elongation_m)
        ref.append(L0 * program.value(k * T))
        if code != OK:
            break
    # Strain zero: the true extension while the controller averages its zero (the piezo held still at the start,
    # ticks 20 to 200: after the piezo settles from the start's reading, before the first level).
    x0 = float(np.mean(ext[20:200]))
    return loop.ring.rows(first, loop.ring.head), np.asarray(ext) - x0 - np.asarray(ref), loop


def program_ticks(program: Program) -> int:
    return int(round(program.duration_s / T))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_strain_step_is_held_within_3_sigma_of_the_extension_noise_from_30_ms_on(seed: int) -> None:
    p = _twin(seed, prony_tau_s=(0.1, 1.0), prony_compliance_ratio=(0.1, 0.2))
    eps = 0.05  # 2.5 µm: a 5 % step, in the linear region (the toe ends at 3 %)
    program = Program([Hold(0.0, 0.3, "baseline"), Hold(eps, 1.5, "relaxation 1")])
    rows, err, _ = _run(p, program)
    sigma = _extension_sigma(p.sensors, p.kc_n_per_m)
    assert 0.6e-9 < sigma < 0.8e-9  # 0.3 nm position, 3 nN / 5 N/m = 0.6 nm force
    step = int(round(0.3 / T))
    after = err[step + 30:]
    assert np.max(np.abs(after)) < 3 * sigma, f"worst {np.max(np.abs(after)) * 1e9:.3f} nm, 3σ {3 * sigma * 1e9:.3f} nm"
    # The fibril relaxed meanwhile: the force fell by its Prony share while the piezo followed it down.
    f = rows[:, COL["f_n"]]
    assert np.mean(f[-100:]) < 0.85 * np.mean(f[step + 30:step + 50])
    # No force command in strain mode; the strain column is the measured strain, at the level.
    assert np.all(np.isnan(rows[:, COL["f_cmd_n"]]))
    assert np.mean(rows[-500:, COL["strain"]]) == pytest.approx(eps, abs=3 * sigma / L0)
    # And at the baseline (strain 0) as well, from its first ticks.
    assert np.max(np.abs(err[30:step - 10])) < 3 * sigma


def test_noise_free_the_extension_follows_the_step_to_a_tenth_of_a_nanometre_and_the_piezo_is_not_overdriven() -> None:
    p = _twin(noise=False, prony_tau_s=(0.1, 1.0), prony_compliance_ratio=(0.1, 0.2))
    program = Program([Hold(0.0, 0.3, "baseline"), Hold(0.05, 1.0, "relaxation 1")])
    rows, err, _ = _run(p, program)
    step = 300
    assert np.max(np.abs(err[step + 30:])) < 0.5e-9
    assert np.max(np.abs(err[step + 100:])) < 0.1e-9
    # The shaped step does not overshoot the extension by more than 1 % of it.
    assert np.max(err[step:]) < 0.01 * 0.05 * L0


def test_a_strain_ramp_is_tracked_at_its_rate() -> None:
    p = _twin(seed=4)
    rate = 0.02  # 2 %/s
    program = Program([Hold(0.0, 0.2, "baseline"), Ramp(0.0, 0.04, 0.04 / rate, "load 1"), Hold(0.04, 0.3, "relaxation 1")])
    rows, err, _ = _run(p, program)
    sigma = _extension_sigma(p.sensors, p.kc_n_per_m)
    ramp = slice(200 + 30, 200 + int(round(0.04 / rate / T)))
    # The shaping delays the reference by 3τ = 4.5 ms: 4.5 pm at this rate, far below the noise.
    assert np.max(np.abs(err[ramp])) < 3 * sigma
    assert np.max(np.abs(err[200 + 2000 + 30:])) < 3 * sigma


@pytest.mark.parametrize("modulus_pa, overshoot_max", [(1.3e9, 0.01), (2.6e9, 0.04)])
def test_a_fibril_as_stiff_as_the_cantilever_or_twice_as_stiff_is_held_too(modulus_pa: float, overshoot_max: float) -> None:
    """K_f ≈ 5 and 10 N/m against K_c = 5 N/m: the deflection loop's gain K_f/(K_c + K_f) is 0.5 and 0.67."""
    d, length = 500e-9, 50e-6
    p = sample_twin_params(d, length, TwinParams(seed=0), modulus_lin_pa=modulus_pa, toe_strain=0.0,
                           yield_stress_pa=None, failure_stress_pa=None, failure_strain=None)
    p = p.model_copy(update={"sensors": SensorParams(force_noise_n=0, force_lsb_n=0, position_noise_m=0, position_lsb_m=0)})
    kf = modulus_pa * math.pi * d ** 2 / 4 / length
    assert kf >= p.kc_n_per_m
    rig = SimulatedRig(p)
    rig.open()
    eps = 0.01
    program = Program([Hold(0.0, 0.1, "baseline"), Hold(eps, 1.0, "relaxation 1")])
    ctrl = StrainController(StrainTuning(), p.kc_n_per_m, length, T, 0.0, 100e-6, program)
    loop = ClosedLoop(rig, ctrl, program, Ring(2000), StrainReference(length, p.kc_n_per_m))
    loop.start()
    plant = rig.plant
    assert isinstance(plant, FibrilPlant)
    x0 = plant.elongation_m
    err = []
    for _ in range(loop.n_ticks):
        loop.tick()
        err.append(plant.elongation_m - x0 - eps * length)
    e = np.asarray(err) / (eps * length)
    assert np.max(e[100:]) < overshoot_max
    assert np.max(np.abs(e[100 + 100:])) < 1e-3  # within 0.1 % of the step from 0.1 s on


def test_the_force_limit_stops_a_strain_run_and_the_piezo_holds() -> None:
    p = _twin(seed=5)
    limits = SafetyLimits(force_max_n=0.3e-6, x_min_m=0.0, x_max_m=100e-6)
    program = Program([Hold(0.0, 0.1, "baseline"), Hold(0.08, 0.5, "relaxation 1")])  # ≈ 1.2 µN at 8 %
    rows, _, loop = _run(p, program, monitor=LimitMonitor(limits, T))
    assert loop.stop_code == FORCE_LIMIT
    assert rows.shape[0] < program_ticks(program)
    assert rows[-1, COL["x_p_cmd_m"]] == rows[-2, COL["x_p_cmd_m"]], "the piezo holds its last command"


def test_a_rupture_under_strain_control_is_caught_and_unloading_on_purpose_is_not() -> None:
    # A fibril that breaks at 4 % strain (rupture strain), loaded to 6 %.
    p = _twin(seed=6, failure_strain=0.04)
    program = Program([Hold(0.0, 0.1, "baseline"), Ramp(0.0, 0.06, 0.3, "load 1"), Hold(0.06, 0.3, "relaxation 1")])
    rows, _, loop = _run(p, program, rupture=RuptureDetector())
    assert loop.stop_code == RUPTURE
    strain_at_stop = rows[-1, COL["strain"]]
    assert 0.035 < strain_at_stop < 0.045
    # An intact fibril unloaded by a step (6 % to 0: the shaped step takes the force off within the detector's
    # 5-tick window) is no break.
    p2 = _twin(seed=7)
    fast = Program([Hold(0.0, 0.1, "baseline"), Hold(0.06, 0.3, "relaxation 1"), Hold(0.0, 0.2, "unload")])
    rows2, _, loop2 = _run(p2, fast, rupture=RuptureDetector())
    assert loop2.stop_code == OK and rows2.shape[0] == program_ticks(fast)
    f = rows2[:, COL["f_n"]]
    assert np.max(f) > 0.3e-6 and abs(np.mean(f[-50:])) < 0.02e-6
