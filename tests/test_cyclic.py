"""Cyclic loading: per-cycle loop area, loss, set and peaks on the realistic twin against its closed form.

The model's truth is the linear part's relaxation modulus (`hardware/sim/fibril_analytic.py`) superposed over the
programmed strain history (Boltzmann), integrated around each cycle on a fine grid: independent of the analysis,
which works on the measured ticks.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest
from api_util import FINISHED, locs, sample
from conftest import in_process_settings, wait_status

from app.analysis.cyclic import analyze_cyclic, loop_integral
from app.loop import COL, ClosedLoop, Ring, StrainReference, run_offline
from app.protocols import CyclicProtocol
from controller import Program
from controller.strain import StrainController
from hardware.sim.fibril_analytic import relaxation_stress_pa
from hardware.sim.twin import SensorParams, SimulatedRig, TwinParams, sample_twin_params

D, L0, T = 300e-9, 50e-6, 1e-3
TWO_UNITS = {"prony_tau_s": (0.3, 3.0), "prony_compliance_ratio": (0.2, 0.3), "flow_viscosity_pa_s": None}


def _twin(seed: int) -> TwinParams:
    p = sample_twin_params(D, L0, TwinParams(seed=seed), **TWO_UNITS)
    return p.model_copy(update={"realistic": p.realistic.linear_viscoelastic()})


def _run(p: TwinParams, proto: CyclicProtocol) -> Any:
    rig = SimulatedRig(p)
    rig.open()
    program = proto.program()
    ctrl = StrainController(proto.control, p.kc_n_per_m, L0, T, p.limits.x_min_m, p.limits.x_max_m, program)
    loop = ClosedLoop(rig, ctrl, program, Ring(int(round(program.duration_s / T)) + 10), StrainReference(L0, p.kc_n_per_m))
    rows = run_offline(loop)
    return rows, analyze_cyclic(rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]], program, mode="strain",
                                diameter_m=D, length_m=L0, kc_n_per_m=p.kc_n_per_m)


def _breakpoints(program: Program) -> tuple[np.ndarray, np.ndarray]:
    """The programmed strain history as (times, strains) at its segments' ends (linear in between)."""
    th = [0.0]
    eh = [program.segments[0].at(0.0)]
    for seg, end in zip(program.segments, program.starts[1:]):
        th.append(end)
        eh.append(seg.end_value())
    return np.asarray(th), np.asarray(eh)


def _model_cycles(p: TwinParams, program: Program, clip: bool = False) -> list[tuple[float, float | None]]:
    """(loop area [J/m³], set strain) of each cycle of the model under the programmed strain (0.1 ms grid)."""
    th, eh = _breakpoints(program)
    out = []
    names = [s.name for s in program.segments]
    k = 1
    while f"load {k}" in names:
        i, j = names.index(f"load {k}"), names.index(f"unload {k}")
        a, u, b = program.starts[i], program.starts[j], program.starts[j + 1]
        t = np.linspace(a, b, int(round((b - a) / 1e-4)) + 1)
        eps = np.interp(t, th, eh)
        sig = relaxation_stress_pa(p.realistic, th, eh, t)
        if clip:
            sig = np.maximum(sig, 0.0)  # the fibril carries no compression: slack below its set
        unl = t >= u
        zero = np.nonzero(sig[unl] <= 0.0)[0]
        set_strain = None
        if zero.size:
            z = int(zero[0])
            su, eu = sig[unl], eps[unl]
            set_strain = float(eu[z - 1] + su[z - 1] / (su[z - 1] - su[z]) * (eu[z] - eu[z - 1]))
        out.append((loop_integral(sig, eps), set_strain))
        k += 1
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_loop_area_per_cycle_within_2_pct_of_the_models_dissipation(seed: int) -> None:
    p = _twin(seed)
    proto = CyclicProtocol(mode="strain", lower_pct=1.0, upper_pct=4.0, rate_pct_per_s=5.0, cycles=4, rest_s=0.2)
    _, res = _run(p, proto)
    model = _model_cycles(p, proto.program())
    assert len(res.cycles) == len(model) == 4
    for c, (w_model, _) in zip(res.cycles, model):
        assert w_model > 0
        assert c.loop_area_j_per_m3 == pytest.approx(w_model, rel=0.02), c.index
        assert c.set_strain is None, "the stress stays above zero between 1 and 4 %"
        assert c.peak_strain == pytest.approx(0.04, rel=0.005)
        assert 0 < c.hysteresis < 1 and 0 < c.loss_coefficient < 1
    # The first cycle dissipates more than the steady one (the slow unit's strain builds up over the first cycles).
    assert res.first_to_steady_loop_area > 1.0
    assert res.first_to_steady_loop_area == pytest.approx(model[0][0] / model[-1][0], rel=0.03)


def test_permanent_set_of_a_cycle_from_zero_within_0_1_pct_strain() -> None:
    p = _twin(3)
    proto = CyclicProtocol(mode="strain", lower_pct=0.0, upper_pct=5.0, rate_pct_per_s=5.0, cycles=1, rest_s=0.5)
    _, res = _run(p, proto)
    (w_model, set_model), = _model_cycles(p, proto.program(), clip=True)
    c = res.cycles[0]
    assert set_model is not None and set_model > 0.005  # the viscous units keep over 0.5 % when the force vanishes
    assert c.set_strain is not None
    assert c.set_strain == pytest.approx(set_model, abs=1e-3)
    assert c.loop_area_j_per_m3 == pytest.approx(w_model, rel=0.02)


# -- through the console ---------------------------------------------------------------------------------------------

@pytest.fixture
def realistic_client(tmp_path: Path) -> Iterator[Any]:
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data", twin_model="realistic"))) as client:
        yield client


@pytest.mark.parametrize("protocol", [
    {"mode": "strain", "lower_pct": 2.0, "upper_pct": 5.0, "rate_pct_per_s": 20.0, "cycles": 3, "baseline_s": 0.3},
    {"mode": "force", "lower_uN": 0.1, "upper_uN": 0.4, "rate_uN_per_s": 1.5, "cycles": 3, "baseline_s": 0.6},
], ids=["strain", "force"])
def test_cyclic_runs_through_the_api_give_a_row_per_cycle(realistic_client: Any, protocol: dict[str, Any]) -> None:
    c = realistic_client
    s = sample(c, f"CYC-{protocol['mode']}", diameter_nm=200, length_um=50)
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": {"kind": "cyclic", **protocol}})
    assert r.status_code == 201, r.text
    run = wait_status(c, r.json()["id"], FINISHED, timeout=30)
    assert run["status"] == "completed", run["failure_reason"]
    assert run["controller_kind"] == ("strain" if protocol["mode"] == "strain" else "auto")
    a = run["results"]["analysis"]
    assert a["kind"] == "cyclic" and not a.get("error"), a
    assert [cy["index"] for cy in a["cycles"]] == [1, 2, 3]
    for cy in a["cycles"]:
        assert cy["loop_area_j_per_m3"] > 0 and 0 < cy["hysteresis"] < 1
    if protocol["mode"] == "strain":
        assert all(cy["peak_strain"] == pytest.approx(0.05, rel=0.01) for cy in a["cycles"])
    else:
        area = math.pi * (200e-9) ** 2 / 4
        assert all(cy["peak_stress_pa"] == pytest.approx(0.4e-6 / area, rel=0.05) for cy in a["cycles"])
    rows = c.get("/api/results", params={"kind": "cyclic"}).json()["rows"]
    assert [row["cycle"] for row in rows] == [1, 2, 3] and rows[0]["mode"] == protocol["mode"]
    assert rows[2]["loop_area_MJ_per_m3"] == pytest.approx(a["cycles"][2]["loop_area_j_per_m3"] / 1e6, rel=1e-12)
    k = run["key_results"]
    assert k["cycles"] == 3 and k["steady_loop_area_MJ_per_m3"] == rows[2]["loop_area_MJ_per_m3"]


@pytest.mark.parametrize("protocol, loc_tail", [
    ({"mode": "strain", "lower_pct": 2.0, "upper_pct": 5.0}, ["protocol", "cyclic"]),  # no rate
    ({"mode": "strain", "lower_pct": 5.0, "upper_pct": 2.0, "rate_pct_per_s": 1.0}, ["protocol", "cyclic"]),
    ({"mode": "force", "lower_uN": 0.1, "upper_uN": 0.4, "rate_uN_per_s": 1.0, "upper_pct": 3.0}, ["protocol", "cyclic"]),
    ({"mode": "strain", "lower_pct": 0.0, "upper_pct": 5.0, "rate_pct_per_s": 2000.0}, ["protocol", "rate_pct_per_s"]),
    ({"mode": "force", "lower_uN": 0.1, "upper_uN": 2000.0, "rate_uN_per_s": 1.0}, ["upper_uN"]),
    ({"mode": "strain", "lower_pct": 0.0, "upper_pct": 5.0, "rate_pct_per_s": 1.0, "strain_limit_pct": 4.0},
     ["protocol", "upper_pct"]),
])
def test_a_bad_cyclic_protocol_is_422_naming_its_field(realistic_client: Any, protocol: dict[str, Any],
                                                      loc_tail: list[Any]) -> None:
    c = realistic_client
    s = sample(c, "CYC-BAD", diameter_nm=200, length_um=50)
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": {"kind": "cyclic", **protocol}})
    assert r.status_code == 422, r.text
    assert any(loc[-len(loc_tail):] == loc_tail for loc in locs(r)), locs(r)


def test_force_cycles_residual_strain_and_loop_area_follow_the_creep_compliance() -> None:
    """Force mode: the residual strain at the lower force and each loop's area, against the creep compliance J(t)
    superposed over the stress the plant actually carried (ε(t) = Σ J(t − t_j) Δσ_j, independent of the analysis).

    Noise-free sensors: with the twin's force noise a tight force loop answers the noise within a tick, which
    correlates the next tick's strain with this tick's force reading and biases the measured loop area by −2 to
    −3 % (docs/analysis.md, Cyclic loading); strain-controlled cycles keep within 2 % with the noise on."""
    from fibril_runs import tracking_settings

    from controller import build_controller
    from hardware.sim.fibril_analytic import creep_compliance_per_pa

    p = _twin(6).model_copy(update={"sensors": SensorParams(force_noise_n=0, force_lsb_n=0, position_noise_m=0,
                                                            position_lsb_m=0)})
    fib = p.realistic
    proto = CyclicProtocol(mode="force", lower_uN=0.2, upper_uN=1.0, rate_uN_per_s=2.0, cycles=3, baseline_s=0.5, rest_s=0.3)
    program = proto.program()
    ctrl = build_controller(tracking_settings(fib), T, p.limits.x_min_m, p.limits.x_max_m)
    rig = SimulatedRig(p)
    rig.open()
    n = int(round(program.duration_s / T))
    loop = ClosedLoop(rig, ctrl, program, Ring(n + 10), StrainReference(L0, p.kc_n_per_m))
    loop.start()
    plant = rig.plant
    sig_true = [plant.stress_pa]  # type: ignore[union-attr]
    first = loop.ring.head
    for _ in range(n):
        loop.tick()
        sig_true.append(plant.stress_pa)  # type: ignore[union-attr]
    rows = loop.ring.rows(first, loop.ring.head)
    res = analyze_cyclic(rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]], program, mode="force",
                         diameter_m=D, length_m=L0, kc_n_per_m=p.kc_n_per_m)
    # The stress the plant carried at the end of each tick k (time (k + 1)T; index 0 is the start), taken as
    # linear between ticks: superposing J over its increments at the midpoints is second-order accurate.
    s = np.asarray(sig_true)
    ts = np.arange(s.size) * T
    ds = np.diff(s, prepend=0.0)
    tj = np.concatenate([[0.0], ts[1:] - T / 2])

    def eps_model(t: np.ndarray) -> np.ndarray:
        out = np.zeros_like(t)
        for i, tt in enumerate(t):
            m = tj <= tt
            out[i] = float(np.sum(creep_compliance_per_pa(fib, tt - tj[m]) * ds[m]))
        return out

    assert len(res.cycles) == 3
    start = res.cycles[0].start_s
    for c in res.cycles:
        # record tick k is read at kT and shows the state the previous tick left: the plant's state at kT
        k = np.arange(int(round(c.start_s / T)), int(round(c.end_s / T)))
        e_m = eps_model(k * T)
        w_model = loop_integral(s[k], e_m)
        assert c.loop_area_j_per_m3 == pytest.approx(w_model, rel=1e-4), c.index
        # the residual strain: the mean over the last 5 % of the unload, less the strain where the first load starts
        unload_s = c.end_s - program.starts[[seg.name for seg in program.segments].index(f"unload {c.index}")]
        end = int(round(c.end_s / T))
        end_k = np.arange(end - max(2, int(round(0.05 * unload_s / T))), end)
        set_model = float(np.mean(eps_model(end_k * T)) - eps_model(np.asarray([start]))[0])
        assert c.set_strain == pytest.approx(set_model, abs=1e-4), c.index  # within 0.01 % strain
        assert c.set_strain > 0.002, "the creep units keep part of the strain at the lower force"
