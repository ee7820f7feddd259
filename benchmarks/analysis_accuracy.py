"""How well the creep and DMA analyses recover a known fibril on the twin, and what the twin costs per tick.

Runs, offline on the twin with the realistic fibril made linear viscoelastic (spring E_lin + Prony
units at 0.1, 1, 10, 100 s + flow, in series), a DMA sweep at 1, 2, 5, 10 Hz and a 300 s creep,
each without sensor noise and with the default (realistic) noise, then prints the analysis
against the closed forms of hardware/sim/fibril_analytic.py:

- DMA: E′ and E″ relative errors per frequency (worst over `--seeds` noise seeds);
- creep: J(t) relative errors at 0.1, 1, 10, 100 s, and the Prony fit's J0, J_i, η_M errors;
- ticks per second of the closed loop with the realistic plant.

    .venv/bin/python benchmarks/analysis_accuracy.py --seeds 3
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from app.analysis import analyze_creep, analyze_dma
from app.loop.tick import ClosedLoop, StrainReference, column, run_offline
from app.loop import Ring
from controller import ControllerKind, ControllerSettings, PIGains, Program, build_controller, creep, sine
from controller.stability import sample_nominal
from hardware.sim import RealisticFibrilParams, SensorParams, SimulatedRig, sample_twin_params
from hardware.sim.fibril_analytic import creep_compliance_per_pa, storage_loss_moduli_pa

KC = 5.0
TICKS_PER_S: list[float] = []
NO_NOISE = SensorParams(force_noise_n=0.0, force_lsb_n=0.0, position_noise_m=0.0, position_lsb_m=0.0)


def run(program: Program, fib: RealisticFibrilParams, sensors: SensorParams, seed: int) -> tuple[np.ndarray, ...]:
    """Record (t, f, x_p) of `program` under a 2-DOF controller tuned for the sample; prints ticks/s."""
    params = sample_twin_params(fib.diameter_m, fib.length_m, **fib.model_dump(exclude={"diameter_m", "length_m"}))
    rig = SimulatedRig(params.model_copy(update={"sensors": sensors, "seed": seed}))
    rig.open()
    nominal = sample_nominal(fib.diameter_m, fib.length_m, fib.modulus_lin_pa, KC, damping_time_s=1e-3, mass_time_s2=1e-7)
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF, nominal=nominal, gains=PIGains(kp_m_per_n=3.0, ki_m_per_n_s=1000.0))
    ctl = build_controller(settings, rig.period_s, rig.limits.x_min_m, rig.limits.x_max_m)
    n = int(round(program.duration_s / rig.period_s))
    loop = ClosedLoop(rig, ctl, program, Ring(n + 1), StrainReference(fib.length_m, KC))
    t0 = time.perf_counter()
    rows = run_offline(loop)
    TICKS_PER_S.append(n / (time.perf_counter() - t0))
    return column(rows, "t_s"), column(rows, "f_n"), column(rows, "x_p_m")



def dma(seeds: int) -> None:
    freqs = [1.0, 2.0, 5.0, 10.0]
    for label, d, cycles, sensors in [
        ("no noise, d = 200 nm", 200e-9, [8, 13, 23, 43], NO_NOISE),
        ("noise, d = 200 nm", 200e-9, [13, 23, 53, 103], SensorParams()),
        ("noise, d = 300 nm", 300e-9, [13, 23, 53, 103], SensorParams()),
    ]:
        fib = RealisticFibrilParams(diameter_m=d).linear_viscoelastic()
        k = (d / 200e-9) ** 2
        program = sine(0.6e-6 * k, 0.15e-6 * k, freqs, cycles, preload_s=5.0)
        worst = np.zeros((len(freqs), 2))
        for seed in range(seeds if sensors is not NO_NOISE else 1):
            t, f, x = run(program, fib, sensors, seed)
            res = analyze_dma(t, f, x, program, diameter_m=d, length_m=fib.length_m, kc_n_per_m=KC)
            for i, p in enumerate(res.points):
                e1, e2 = storage_loss_moduli_pa(fib, p.frequency_hz)
                err = np.array([p.storage_modulus_pa / e1 - 1, p.loss_modulus_pa / e2 - 1])
                worst[i] = np.where(np.abs(err) > np.abs(worst[i]), err, worst[i])
        print(f"DMA, {label}, cycles {cycles} (3 skipped):")
        for fr, (a, b) in zip(freqs, worst):
            print(f"  {fr:4g} Hz  E' {100 * a:+.3f} %   E'' {100 * b:+.2f} %")


def creep_run(seeds: int) -> None:
    fib = RealisticFibrilParams().linear_viscoelastic()
    hold_n = 0.6e-6
    program = creep(0.0, 0.5, hold_n, 0.01, 300.0)
    for label, sensors, n_seeds in [("no noise", NO_NOISE, 1), ("noise", SensorParams(), seeds)]:
        for seed in range(n_seeds):
            t, f, x = run(program, fib, sensors, seed)
            res = analyze_creep(t, f, x, program, diameter_m=fib.diameter_m, length_m=fib.length_m, kc_n_per_m=KC)
            errs = {k: v / float(creep_compliance_per_pa(fib, float(k))) - 1 for k, v in res.compliance_at.items()}
            pr = res.prony
            assert pr is not None and fib.flow_viscosity_pa_s is not None
            units = [g / w - 1 for g, w in zip(pr.compliance_per_pa, fib.prony_compliances_per_pa())]
            print(f"creep, {label}, seed {seed}: fit from {res.fit_from_s:.3f} s")
            print("  J(t) " + "  ".join(f"{k} s {100 * e:+.3f} %" for k, e in errs.items()))
            print(f"  Prony J0 {100 * (pr.j0_per_pa * fib.modulus_lin_pa - 1):+.2f} %  "
                  + "  ".join(f"J({tau:g} s) {100 * e:+.1f} %" for tau, e in zip(pr.tau_s, units))
                  + f"  η_M {100 * ((pr.flow_viscosity_pa_s or float('inf')) / fib.flow_viscosity_pa_s - 1):+.1f} %"
                  + f"  R² {pr.r2:.6f} (SLS {res.sls.r2 if res.sls else float('nan'):.3f},"
                  f" Burgers {res.burgers.r2 if res.burgers else float('nan'):.3f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="noise seeds per noisy case")
    args = ap.parse_args()
    dma(args.seeds)
    creep_run(args.seeds)
    tps = TICKS_PER_S
    print(f"closed loop with the realistic plant: median {np.median(tps):.0f} ticks/s (best {max(tps):.0f})")


if __name__ == "__main__":
    main()
