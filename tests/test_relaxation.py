"""Stress relaxation: the twin's closed form, the plant against it, and the analysis against both.

- the closed form E(t) (`relaxation_spectrum`, from the zeros of the operational compliance) against an
  independent solution of the constitutive equations under a held strain (the matrix exponential);
- the plant itself, held at a strain by the strain controller, against Boltzmann superposition of the closed
  form over the strain the plant actually went through;
- the analysis of noisy runs on the realistic twin against the closed form (E(t) within 1 % from 0.1 s on,
  Prony times within 5 %), a ladder's incremental moduli, and the protocol through the API.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest
from api_util import FINISHED, locs, sample
from conftest import in_process_settings, wait_status
from scipy.linalg import expm

from app.analysis.relaxation import analyze_relaxation
from app.loop import COL, ClosedLoop, Ring, StrainReference, run_offline
from app.protocols import RelaxationProtocol
from controller.strain import StrainController
from hardware.sim.fibril_analytic import relaxation_modulus_pa, relaxation_spectrum, relaxation_stress_pa
from hardware.sim.fibril_plant import FibrilPlant, RealisticFibrilParams
from hardware.sim.twin import SensorParams, SimulatedRig, TwinParams, sample_twin_params

D, L0, T = 300e-9, 50e-6, 1e-3
AREA = math.pi * D ** 2 / 4
TWO_UNITS = {"prony_tau_s": (0.3, 3.0), "prony_compliance_ratio": (0.2, 0.3), "flow_viscosity_pa_s": None}
"""A fibril whose relaxation times (≈ 0.25 and 2.4 s) lie well inside a 20 s hold."""


def _held_strain_stress(params: RealisticFibrilParams, t: float) -> float:
    """σ(t)/ε0 for ε held at ε0 from t = 0, solving the series model's equations directly: state (ε_i, ε_M),
    σ = E(ε0 − Σε_i − ε_M), ε_i' = (J_i σ − ε_i)/τ_i, ε_M' = σ/η_M; exact by the matrix exponential."""
    e = params.modulus_lin_pa
    js, taus = params.prony_compliances_per_pa(), params.prony_tau_s
    n = len(js)
    flow = params.flow_viscosity_pa_s
    m = n + 1
    a = np.zeros((m + 1, m + 1))  # the last column is the constant input ε0 = 1
    for i in range(n):
        a[i, :m] -= js[i] * e / taus[i]
        a[i, i] -= 1.0 / taus[i]
        a[i, m] = js[i] * e / taus[i]
    if flow is not None:
        a[n, :m] -= e / flow
        a[n, m] = e / flow
    x = expm(a * t)[:m, m]
    return float(e * (1.0 - x.sum()))


@pytest.mark.parametrize("fibril", [RealisticFibrilParams(), RealisticFibrilParams(**TWO_UNITS)], ids=["default", "two-units"])
def test_closed_form_relaxation_modulus_solves_the_constitutive_equations(fibril: RealisticFibrilParams) -> None:
    lin = fibril.linear_viscoelastic()
    e_inf, terms = relaxation_spectrum(lin)
    assert e_inf + sum(ek for _, ek in terms) == pytest.approx(lin.modulus_lin_pa, rel=1e-12), "E(0) = E_lin"
    assert all(ek > 0 for _, ek in terms) and len(terms) == len(lin.prony_tau_s) + (lin.flow_viscosity_pa_s is not None)
    if lin.flow_viscosity_pa_s is None:
        assert e_inf == pytest.approx(1 / (1 / lin.modulus_lin_pa + sum(lin.prony_compliances_per_pa())), rel=1e-12)
    for t in (1e-3, 0.05, 0.3, 1.0, 7.0, 40.0, 300.0, 5000.0):
        assert float(relaxation_modulus_pa(lin, t)) == pytest.approx(_held_strain_stress(lin, t), rel=1e-9), t
    # Relaxation is faster than retardation: each λ_k lies below its τ_k.
    lams = [lam for lam, _ in terms][: len(lin.prony_tau_s)]
    assert all(lam < tau for lam, tau in zip(lams, sorted(lin.prony_tau_s)))


def _twin(seed: int, noise: bool = True, **fibril: Any) -> TwinParams:
    p = sample_twin_params(D, L0, TwinParams(seed=seed), **fibril)
    p = p.model_copy(update={"realistic": p.realistic.linear_viscoelastic()})
    if not noise:
        p = p.model_copy(update={"sensors": SensorParams(force_noise_n=0, force_lsb_n=0, position_noise_m=0, position_lsb_m=0)})
    return p


def _run(p: TwinParams, proto: RelaxationProtocol, record_truth: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """The run's tick rows; with record_truth also the plant's true (strain, stress) per tick."""
    rig = SimulatedRig(p)
    rig.open()
    program = proto.program()
    ctrl = StrainController(proto.control, p.kc_n_per_m, L0, T, p.limits.x_min_m, p.limits.x_max_m, program)
    n = int(round(program.duration_s / T))
    loop = ClosedLoop(rig, ctrl, program, Ring(n + 10), StrainReference(L0, p.kc_n_per_m))
    if not record_truth:
        return run_offline(loop), None
    loop.start()
    plant = rig.plant
    assert isinstance(plant, FibrilPlant)
    truth = []
    first = loop.ring.head
    for _ in range(n):
        loop.tick()
        truth.append((plant.time_s, plant.strain, plant.stress_pa))
    return loop.ring.rows(first, loop.ring.head), np.asarray(truth)


def test_the_plant_held_at_a_strain_relaxes_as_the_closed_form_says() -> None:
    p = _twin(0, noise=False, **TWO_UNITS)
    proto = RelaxationProtocol(levels_pct=[4.0], baseline_s=0.2, hold_s=8.0)
    _, truth = _run(p, proto, record_truth=True)
    assert truth is not None
    t, eps, sigma = truth[:, 0], truth[:, 1], truth[:, 2]
    # Boltzmann superposition of the closed form over the strain the plant went through (piecewise linear
    # between its ticks), from 50 ms after the step on.
    late = t >= 0.25
    want = relaxation_stress_pa(p.realistic, t, eps, t[late])
    rel = np.abs(sigma[late] / want - 1)
    assert np.max(rel) < 1e-6, f"worst {np.max(rel):.2e}"
    # and the stress did relax, towards E_∞/E_lin = 2/3 of its instantaneous value
    assert 0.66 < sigma[-1] / np.max(sigma) < 0.7


def _analyse(rows: np.ndarray, proto: RelaxationProtocol, kc: float) -> Any:
    return analyze_relaxation(rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]], proto.program(),
                              diameter_m=D, length_m=L0, kc_n_per_m=kc)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_relaxation_modulus_within_1_pct_from_0_1_s_and_prony_times_within_5_pct(seed: int) -> None:
    p = _twin(seed, **TWO_UNITS)
    proto = RelaxationProtocol(levels_pct=[5.0], baseline_s=0.5, hold_s=20.0)
    rows, _ = _run(p, proto)
    res = _analyse(rows, proto, p.kc_n_per_m)
    lv = res.first
    assert lv.strain_held == pytest.approx(0.05, rel=1e-3)
    # E(t) at the decade times (local line fits) ...
    for key in ("0.1", "1", "10"):
        got = lv.modulus_at[key]
        assert got is not None
        assert got == pytest.approx(float(relaxation_modulus_pa(p.realistic, float(key))), rel=0.01), key
    # ... and everywhere from 0.1 s to the end of the hold, on 20 log bins per decade of the record itself
    t = rows[:, COL["t_s"]] - lv.time_origin_s
    strain_zero_f = np.mean(rows[(rows[:, COL["t_s"]] >= 0.25) & (rows[:, COL["t_s"]] < 0.48), COL["f_n"]])
    e_t = (rows[:, COL["f_n"]] - strain_zero_f) / AREA / lv.strain_held
    edges = np.geomspace(0.1, t[-1], 47)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (t >= lo) & (t < hi)
        tm, em = float(np.mean(t[sel])), float(np.mean(e_t[sel]))
        assert em == pytest.approx(float(relaxation_modulus_pa(p.realistic, tm)), rel=0.01), tm
    # The Prony fit: the model's number of terms, its relaxation times within 5 %, E_∞ within 1 %.
    fit = lv.prony
    assert fit is not None, lv.prony_error
    e_inf, terms = relaxation_spectrum(p.realistic)
    assert fit.n_terms == len(terms) == 2
    for got_lam, (lam, _) in zip(fit.times_s, terms):
        assert got_lam == pytest.approx(lam, rel=0.05)
    for got_e, (_, ek) in zip(fit.moduli_pa, terms):
        assert got_e == pytest.approx(ek, rel=0.05)
    assert fit.e_inf_pa == pytest.approx(e_inf, rel=0.01)
    # Its residuals are the noise: no more than 0.5 % of E_lin rms over the bins, and they average out.
    assert fit.rms_pa < 0.005 * p.realistic.modulus_lin_pa
    assert abs(float(np.mean(fit.residual_pa))) < 0.2 * fit.rms_pa


def test_one_term_fibril_selects_one_term() -> None:
    p = _twin(4, prony_tau_s=(1.0,), prony_compliance_ratio=(0.4,), flow_viscosity_pa_s=None)
    proto = RelaxationProtocol(levels_pct=[5.0], baseline_s=0.5, hold_s=10.0)
    rows, _ = _run(p, proto)
    fit = _analyse(rows, proto, p.kc_n_per_m).first.prony
    (lam, _), = relaxation_spectrum(p.realistic)[1]
    assert fit.n_terms == 1 and fit.times_s[0] == pytest.approx(lam, rel=0.05)


def test_a_ladder_gives_each_levels_incremental_modulus_by_superposition() -> None:
    p = _twin(5, **TWO_UNITS)
    proto = RelaxationProtocol(levels_pct=[2.0, 4.0, 6.0], baseline_s=0.5, hold_s=5.0, rate_pct_per_s=20.0)
    rows, _ = _run(p, proto)
    res = _analyse(rows, proto, p.kc_n_per_m)
    assert [lv.index for lv in res.levels] == [1, 2, 3]
    e_of = lambda t: np.where(np.asarray(t) >= 0, relaxation_modulus_pa(p.realistic, np.maximum(t, 0.0)), 0.0)  # noqa: E731
    origins = [lv.time_origin_s for lv in res.levels]
    steps = [lv.strain_step for lv in res.levels]
    # A ramp at 20 %/s for 2 % takes 0.1 s: its centroid is its midpoint.
    for lv, start in zip(res.levels, (0.5, 5.6, 10.7)):
        assert lv.time_origin_s == pytest.approx(start + 0.05, abs=2e-3)
        assert lv.strain_held == pytest.approx(lv.strain_commanded, rel=2e-3)

    def sigma(t: float) -> float:  # Boltzmann superposition of ideal steps at the analysis' own origins
        return float(sum(e_of(t - t0) * de for t0, de in zip(origins, steps)))

    for i, lv in enumerate(res.levels):
        prev_end = sigma(origins[i] - 0.05) if i else 0.0  # stress at the end of the previous hold
        for key in ("0.1", "1"):
            want = (sigma(origins[i] + float(key)) - prev_end) / steps[i]
            assert lv.modulus_at[key] == pytest.approx(want, rel=0.015), (lv.index, key)
        assert 0 < lv.relaxed_fraction < 1


# -- through the console ---------------------------------------------------------------------------------------------

@pytest.fixture
def realistic_client(tmp_path: Path) -> Iterator[Any]:
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data", twin_model="realistic"))) as client:
        yield client


def test_a_relaxation_run_through_the_api_is_strain_controlled_analysed_and_a_result_row_per_level(realistic_client: Any) -> None:
    c = realistic_client
    s = sample(c, "REL-1", species="rat", diameter_nm=200, length_um=50)
    proto = {"kind": "relaxation", "baseline_s": 0.3, "levels_pct": [4.0, 6.0], "hold_s": 0.6}
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": proto})
    assert r.status_code == 201, r.text
    run = wait_status(c, r.json()["id"], FINISHED, timeout=30)
    assert run["status"] == "completed", run["failure_reason"]
    assert run["controller_kind"] == "strain" and run["controller"]["kind"] == "strain"
    assert "strain control" in run["rig"]["controller_note"]
    a = run["results"]["analysis"]
    assert a["kind"] == "relaxation" and not a.get("error"), a
    assert [lv["index"] for lv in a["levels"]] == [1, 2]
    for lv, level in zip(a["levels"], (0.04, 0.06)):
        assert lv["strain_held"] == pytest.approx(level, rel=0.01)
        assert lv["stress_peak_pa"] > lv["stress_end_pa"] > 0
    k = run["key_results"]
    assert k["levels"] == 2 and k["strain_held_pct"] == pytest.approx(a["levels"][0]["strain_held"] * 100, rel=1e-12)
    # No force command in a strain run: the stored column is null, the strain column follows the program.
    data = c.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()["data"]
    assert all(v is None for v in data["f_cmd_uN"])
    assert np.mean(np.asarray(data["strain"][-100:], float)) == pytest.approx(0.06, rel=0.01)
    doc = c.get("/api/results", params={"kind": "relaxation"}).json()
    assert [row["level"] for row in doc["rows"]] == [1, 2] and doc["rows"][0]["run_id"] == run["id"]
    row = doc["rows"][1]
    assert row["strain_held_pct"] == pytest.approx(a["levels"][1]["strain_held"] * 100, rel=1e-12)
    assert row["stress_end_MPa"] == pytest.approx(a["levels"][1]["stress_end_pa"] / 1e6, rel=1e-12)
    assert [x["id"] for x in c.get("/api/runs", params={"kind": "relaxation"}).json()] == [run["id"]]


@pytest.mark.parametrize("protocol, loc_tail", [
    ({"levels_pct": [4.0, 3.0]}, ["protocol", "relaxation"]),  # the model's own check: "levels_pct must increase"
    ({"levels_pct": [0.0]}, ["levels_pct", 0]),
    ({"levels_pct": [4.0, 8.0], "strain_limit_pct": 5.0}, ["levels_pct", 1]),
    ({"levels_pct": [70.0]}, ["levels_pct"]),
    ({"hold_s": 0.005}, ["hold_s"]),
    ({"control": {"ki_per_s": -1}}, ["control", "ki_per_s"]),
])
def test_a_bad_relaxation_protocol_is_422_naming_its_field(realistic_client: Any, protocol: dict[str, Any],
                                                          loc_tail: list[Any]) -> None:
    c = realistic_client
    s = sample(c, "REL-BAD", diameter_nm=200, length_um=50)
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": {"kind": "relaxation", **protocol}})
    assert r.status_code == 422, r.text
    assert any(loc[-len(loc_tail):] == loc_tail for loc in locs(r)), locs(r)
    assert all(e["msg"] for e in r.json()["detail"])


def test_sequence_files_carry_relaxation_and_cycles_and_name_a_bad_level() -> None:
    import json

    from app.protocols import CyclicProtocol
    from app.sequence_files import SequenceFileError, parse_sequence

    doc = {"runs": [
        {"protocol": {"kind": "cyclic", "mode": "strain", "lower_pct": 0, "upper_pct": 3, "rate_pct_per_s": 2, "cycles": 5}},
        {"protocol": {"kind": "relaxation", "levels_pct": [2, 4, 6], "rate_pct_per_s": 10, "hold_s": 30}},
    ]}
    seq = parse_sequence(json.dumps(doc, indent=2), "lab.json")
    assert [type(r.protocol) for r in seq.runs] == [CyclicProtocol, RelaxationProtocol]
    relax = seq.runs[1].protocol
    assert isinstance(relax, RelaxationProtocol)
    names = [s.name for s in relax.program().segments]
    assert names == ["baseline", "load 1", "relaxation 1", "load 2", "relaxation 2", "load 3", "relaxation 3"]
    bad = {"runs": [{"protocol": {"kind": "relaxation", "levels_pct": [2, 1], "hold_s": 30}}]}
    with pytest.raises(SequenceFileError, match=r"runs\[0\]\.protocol \(line \d+\): levels_pct must increase"):
        parse_sequence(json.dumps(bad, indent=2), "bad.json")
