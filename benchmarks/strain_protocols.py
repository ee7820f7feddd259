"""Figures of strain control, stress relaxation and cyclic loading on the realistic twin against its closed forms.

    PYTHONPATH=. .venv/bin/python benchmarks/strain_protocols.py [--seeds 5]

Prints, over noise seeds:

- strain hold: the worst |true extension − reference| from 30 ms after a 5 % step to the end of a 1.5 s hold,
  against 3σ of an extension reading (σ from the twin's sensor parameters);
- relaxation (5 %, 20 s hold, a fibril with two Prony units and no flow): the worst relative error of E(t) on
  log bins from 0.1 s on, and of the Prony fit's relaxation times, against the closed form;
- cycles (1–4 % at 5 %/s, 4 cycles): the worst relative error of the loop area per cycle against the model's
  dissipation; and a 0–5 % cycle's set strain against the closed form's.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from app.analysis.cyclic import analyze_cyclic, loop_integral
from app.analysis.relaxation import analyze_relaxation
from app.loop import COL, ClosedLoop, Ring, StrainReference
from app.protocols import CyclicProtocol, RelaxationProtocol
from controller import Program
from controller.strain import StrainController, StrainTuning
from hardware.sim.fibril_analytic import relaxation_modulus_pa, relaxation_spectrum, relaxation_stress_pa
from hardware.sim.twin import SimulatedRig, TwinParams, sample_twin_params

D, L0, T = 300e-9, 50e-6, 1e-3
TWO_UNITS = {"prony_tau_s": (0.3, 3.0), "prony_compliance_ratio": (0.2, 0.3), "flow_viscosity_pa_s": None}


def twin(seed: int, linear: bool, **fibril: object) -> TwinParams:
    p = sample_twin_params(D, L0, TwinParams(seed=seed), **fibril)
    return p.model_copy(update={"realistic": p.realistic.linear_viscoelastic()}) if linear else p


def run(p: TwinParams, program: Program, tuning: StrainTuning) -> tuple[np.ndarray, np.ndarray]:
    """Tick rows and the true extension per tick."""
    rig = SimulatedRig(p)
    rig.open()
    ctrl = StrainController(tuning, p.kc_n_per_m, L0, T, p.limits.x_min_m, p.limits.x_max_m, program)
    n = int(round(program.duration_s / T))
    loop = ClosedLoop(rig, ctrl, program, Ring(n + 10), StrainReference(L0, p.kc_n_per_m))
    loop.start()
    ext = np.empty(n)
    first = loop.ring.head
    for k in range(n):
        loop.tick()
        ext[k] = rig.plant.elongation_m  # type: ignore[union-attr]
    return loop.ring.rows(first, loop.ring.head), ext


def strain_hold(seed: int) -> tuple[float, float]:
    from controller import Hold
    p = twin(seed, False, prony_tau_s=(0.1, 1.0), prony_compliance_ratio=(0.1, 0.2))
    program = Program([Hold(0.0, 0.3, "baseline"), Hold(0.05, 1.5, "relaxation 1")])
    _, ext = run(p, program, StrainTuning())
    ref = L0 * program.values(np.arange(ext.size) * T)
    err = ext - float(np.mean(ext[20:200])) - ref
    s = p.sensors
    sigma = math.sqrt(s.position_noise_m ** 2 + s.position_lsb_m ** 2 / 12
                      + (s.force_noise_n ** 2 + s.force_lsb_n ** 2 / 12) / p.kc_n_per_m ** 2)
    return float(np.max(np.abs(err[330:]))), 3 * sigma


def relaxation(seed: int) -> tuple[float, float]:
    p = twin(seed, True, **TWO_UNITS)
    proto = RelaxationProtocol(levels_pct=[5.0], baseline_s=0.5, hold_s=20.0)
    rows, _ = run(p, proto.program(), proto.control)
    res = analyze_relaxation(rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]], proto.program(),
                             diameter_m=D, length_m=L0, kc_n_per_m=p.kc_n_per_m)
    lv = res.first
    t = rows[:, COL["t_s"]] - lv.time_origin_s
    f_ref = np.mean(rows[(rows[:, COL["t_s"]] >= 0.25) & (rows[:, COL["t_s"]] < 0.48), COL["f_n"]])
    e_t = (rows[:, COL["f_n"]] - f_ref) / (math.pi * D ** 2 / 4) / lv.strain_held
    edges = np.geomspace(0.1, t[-1], 47)
    worst = 0.0
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (t >= lo) & (t < hi)
        worst = max(worst, abs(float(np.mean(e_t[sel])) / float(relaxation_modulus_pa(p.realistic, float(np.mean(t[sel])))) - 1))
    _, terms = relaxation_spectrum(p.realistic)
    assert lv.prony is not None
    lam_err = max(abs(a / b - 1) for a, (b, _) in zip(lv.prony.times_s, terms)) if lv.prony.n_terms == len(terms) else math.inf
    return worst, lam_err


def model_cycles(p: TwinParams, program: Program, clip: bool) -> list[tuple[float, float | None]]:
    th = np.asarray([0.0, *program.starts[1:]])
    eh = np.asarray([program.segments[0].at(0.0), *(s.end_value() for s in program.segments)])
    names = [s.name for s in program.segments]
    out = []
    k = 1
    while f"load {k}" in names:
        i, j = names.index(f"load {k}"), names.index(f"unload {k}")
        a, u, b = program.starts[i], program.starts[j], program.starts[j + 1]
        tt = np.linspace(a, b, int(round((b - a) / 1e-4)) + 1)
        eps = np.interp(tt, th, eh)
        sig = relaxation_stress_pa(p.realistic, th, eh, tt)
        if clip:
            sig = np.maximum(sig, 0.0)
        su, eu = sig[tt >= u], eps[tt >= u]
        z = np.nonzero(su <= 0.0)[0]
        st = float(eu[z[0] - 1] + su[z[0] - 1] / (su[z[0] - 1] - su[z[0]]) * (eu[z[0]] - eu[z[0] - 1])) if z.size else None
        out.append((loop_integral(sig, eps), st))
        k += 1
    return out


def cycles(seed: int) -> tuple[float, float]:
    p = twin(seed, True, **TWO_UNITS)
    worst = 0.0
    proto = CyclicProtocol(mode="strain", lower_pct=1.0, upper_pct=4.0, rate_pct_per_s=5.0, cycles=4, rest_s=0.2)
    rows, _ = run(p, proto.program(), proto.control)
    res = analyze_cyclic(rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]], proto.program(), mode="strain",
                         diameter_m=D, length_m=L0, kc_n_per_m=p.kc_n_per_m)
    for c, (w, _) in zip(res.cycles, model_cycles(p, proto.program(), False)):
        worst = max(worst, abs(c.loop_area_j_per_m3 / w - 1))
    one = CyclicProtocol(mode="strain", lower_pct=0.0, upper_pct=5.0, rate_pct_per_s=5.0, cycles=1, rest_s=0.5)
    rows, _ = run(p, one.program(), one.control)
    res = analyze_cyclic(rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]], one.program(), mode="strain",
                         diameter_m=D, length_m=L0, kc_n_per_m=p.kc_n_per_m)
    (_, st), = model_cycles(p, one.program(), True)
    got = res.cycles[0].set_strain
    return worst, math.inf if got is None or st is None else abs(got - st)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    print("seed  hold worst [nm]  3σ [nm]  E(t) worst ≥0.1 s [%]  Prony λ worst [%]  loop area worst [%]  set error [% strain]")
    for seed in range(1, args.seeds + 1):
        w, bound = strain_hold(seed)
        e_err, lam_err = relaxation(seed)
        a_err, s_err = cycles(seed)
        print(f"{seed:4d}  {w * 1e9:15.3f}  {bound * 1e9:7.3f}  {e_err * 100:21.3f}  {lam_err * 100:17.2f}  "
              f"{a_err * 100:19.3f}  {s_err * 100:20.4f}")


if __name__ == "__main__":
    main()
