"""A creep after a preload (0.1 µN for 1 s, then 1.0 µN for 30 s) on the paper and realistic twins: J(t) against
the closed form of the force increment, with and without the preload's continuing response subtracted.

Prints the relative error of J at 0.1, 1 and 10 s, the worst over the resampled curve from 0.1 s on, and the
Burgers dashpot η1 against the paper fibril's L0/(A·K_e). Run (about ten seconds):

    PYTHONPATH=. .venv/bin/python benchmarks/creep_preload.py
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from app.analysis import analyze_creep  # noqa: E402
from app.loop import Ring  # noqa: E402
from app.loop.tick import ClosedLoop, StrainReference, column, run_offline  # noqa: E402
from controller import ControllerKind, ControllerSettings, PIGains, build_controller, creep  # noqa: E402
from fibril_runs import NO_NOISE, run_program  # noqa: E402
from hardware.sim import LinearFibrilParams, RealisticFibrilParams, SimulatedRig, TwinParams  # noqa: E402
from hardware.sim.fibril_analytic import creep_compliance_per_pa  # noqa: E402

D, L0, KC = 200e-9, 50e-6, 5.0
AREA = math.pi * D * D / 4
PROGRAM = creep(0.1e-6, 1.0, 1.0e-6, 0.005, 30.0)


def paper_j(t: np.ndarray) -> np.ndarray:
    fib = LinearFibrilParams()
    m, d, k, ke = fib.mf_kg, fib.df_ns_per_m, fib.kf_n_per_m, fib.ke_m_per_n_s
    root = math.sqrt(d * d - 4 * m * k)
    s1, s2 = (-d + root) / (2 * m), (-d - root) / (2 * m)
    return ((1 - (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s2 - s1)) / k + ke * t) * AREA / L0


def report(name: str, t: np.ndarray, f: np.ndarray, x: np.ndarray, truth, eta1: float | None) -> None:  # type: ignore[no-untyped-def]
    for subtract in (False, True):
        r = analyze_creep(t, f, x, PROGRAM, diameter_m=D, length_m=L0, kc_n_per_m=KC, fit_from_s=0.1,
                          subtract_preload=subtract)
        tt = np.asarray(r.resampled_t_s)
        err = np.asarray(r.resampled_compliance_per_pa) / truth(tt) - 1
        at = ", ".join(f"{k} s {100 * (v / float(truth(np.array(float(k)))) - 1):+.2f} %" for k, v in r.compliance_at.items())
        k = int(np.argmax(np.abs(err)))
        line = f"{name:9s} {'increment' if subtract else 'ε/σ0':9s} {at}; worst {100 * err[k]:+.2f} % at {tt[k]:.3g} s"
        if eta1 is not None and r.burgers is not None and r.burgers.parameters["eta1_pa_s"]:
            line += f"; η1 {100 * (r.burgers.parameters['eta1_pa_s'] / eta1 - 1):+.2f} %"
        print(line)


def main() -> None:
    rig = SimulatedRig(TwinParams(sensors=NO_NOISE))
    rig.open()
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF, gains=PIGains(kp_m_per_n=0.1, ki_m_per_n_s=200.0))
    ctrl = build_controller(settings, rig.period_s, rig.limits.x_min_m, rig.limits.x_max_m)
    n = int(round(PROGRAM.duration_s / rig.period_s))
    rows = run_offline(ClosedLoop(rig, ctrl, PROGRAM, Ring(n + 1), StrainReference(L0, KC)))
    report("paper", column(rows, "t_s"), column(rows, "f_n"), column(rows, "x_p_m"), paper_j,
           L0 / (AREA * LinearFibrilParams().ke_m_per_n_s))
    fib = RealisticFibrilParams().linear_viscoelastic()
    run = run_program(PROGRAM, fib)
    report("realistic", run.t_s, run.f_n, run.x_p_m, lambda tt: creep_compliance_per_pa(fib, tt), None)


if __name__ == "__main__":
    main()
