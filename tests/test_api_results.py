"""/api/results in process (`app_client`): analysed runs of one kind across samples, their filters, JSON and CSV.

The analysed values themselves (DMA moduli, creep compliance on the realistic twin) are tested over a real
server in tests/test_analysis_runs.py; here the rules a script relies on: which runs are rows, which filter
keeps which, the sample's fields on each row, CSV holding the JSON's values, and 422 for bad queries.
"""

from __future__ import annotations

import csv
import math
import io
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from api_util import FINISHED, locs, sample, step
from conftest import in_process_settings, wait_status


def _run(c: Any, sample_id: int, protocol: dict[str, Any], controller: str = "auto") -> dict[str, Any]:
    r = c.post("/api/runs", json={"sample_id": sample_id, "protocol": protocol, "controller": {"kind": controller}})
    assert r.status_code == 201, r.text
    run = wait_status(c, r.json()["id"], FINISHED)
    assert run["status"] == "completed", run["failure_reason"]
    return run


@pytest.fixture
def analysed(app_client: Any) -> dict[str, Any]:
    """Two samples; a step on each (controllers auto and 2dof) and a creep on the second."""
    mouse = sample(app_client, "MTT-1", species="mouse", tissue="tail tendon", diameter_nm=150, length_um=40,
                   donor_age="14 months")
    rat = sample(app_client, "RAT-1", species="rat", tissue="Achilles tendon", diameter_nm=300, length_um=55)
    step_mouse = _run(app_client, mouse["id"], step(step_uN=0.4))
    step_rat = _run(app_client, rat["id"], step(step_uN=0.3), controller="2dof")
    creep_rat = _run(app_client, rat["id"], {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.2, "hold_uN": 0.8,
                                             "ramp_s": 0.05, "hold_s": 0.5})
    return {"mouse": mouse, "rat": rat, "step_mouse": step_mouse, "step_rat": step_rat, "creep_rat": creep_rat}


def _ids(c: Any, **params: Any) -> list[int]:
    r = c.get("/api/results", params=params)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["n"] == len(doc["rows"]) and doc["kind"] == params["kind"]
    return [row["run_id"] for row in doc["rows"]]


def test_each_analysed_run_of_the_kind_is_a_row_with_its_samples_fields(app_client: Any, analysed: dict[str, Any]) -> None:
    rows = app_client.get("/api/results", params={"kind": "step"}).json()["rows"]
    assert [r["run_id"] for r in rows] == [analysed["step_mouse"]["id"], analysed["step_rat"]["id"]], "oldest first"
    mouse, run = analysed["mouse"], analysed["step_mouse"]
    first = rows[0]
    assert {k: first[k] for k in ("sample_id", "label", "species", "tissue", "donor_age", "diameter_nm", "length_um")} == {
        "sample_id": mouse["id"], "label": "MTT-1", "species": "mouse", "tissue": "tail tendon",
        "donor_age": "14 months", "diameter_nm": 150, "length_um": 40}
    # The controller that ran (on the paper's twin auto gives way to the paper's 2dof-mec, and the run says so).
    assert (first["controller"], first["status"]) == (run["controller_kind"], "completed")
    assert rows[1]["controller"] == "2dof"
    assert first["step_uN"] == pytest.approx(0.4), "the analysed step is the commanded one"
    # The row's step figures are the run's key results under the same names.
    for key, value in run["key_results"].items():
        if key in first:
            assert first[key] == value, key
    assert _ids(app_client, kind="creep") == [analysed["creep_rat"]["id"]]
    assert _ids(app_client, kind="dma") == []


def test_filters_keep_the_rows_of_matching_samples_and_runs(app_client: Any, analysed: dict[str, Any]) -> None:
    c = app_client
    sm, sr = analysed["step_mouse"]["id"], analysed["step_rat"]["id"]
    assert _ids(c, kind="step", species="MOUSE") == [sm]
    assert _ids(c, kind="step", tissue="achilles tendon") == [sr]
    assert _ids(c, kind="step", label="rat") == [sr]
    assert _ids(c, kind="step", label="%") == []
    assert _ids(c, kind="step", sample_id=analysed["rat"]["id"]) == [sr]
    assert _ids(c, kind="step", diameter_min_nm=200) == [sr]
    assert _ids(c, kind="step", diameter_max_nm=200) == [sm]
    assert _ids(c, kind="step", diameter_min_nm=151) == [sr]
    assert _ids(c, kind="step", controller="2dof") == [sr]
    assert _ids(c, kind="step", controller="fb") == []
    assert _ids(c, kind="step", species="mouse", controller="2dof") == []


def test_csv_holds_the_json_rows(app_client: Any, analysed: dict[str, Any]) -> None:
    rows = app_client.get("/api/results", params={"kind": "step"}).json()["rows"]
    r = app_client.get("/api/results", params={"kind": "step", "format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert 'filename="step-results.csv"' in r.headers["content-disposition"]
    table = list(csv.DictReader(io.StringIO(r.text)))
    assert len(table) == len(rows) == 2
    for got, want in zip(table, rows):
        assert set(got) == set(want)
        for key, value in want.items():
            if value is None:
                assert got[key] == "", key
            elif isinstance(value, (int, float)) and not isinstance(value, bool):
                assert float(got[key]) == pytest.approx(value, rel=1e-12), key
            else:
                assert got[key] == str(value), key


def test_no_analysed_run_gives_no_rows(app_client: Any) -> None:
    sample(app_client, "unrun", length_um=40)
    assert app_client.get("/api/results", params={"kind": "creep"}).json() == {"kind": "creep", "n": 0, "rows": []}
    r = app_client.get("/api/results", params={"kind": "creep", "format": "csv"})
    assert r.status_code == 200 and list(csv.reader(io.StringIO(r.text))) == [["run_id"]]


@pytest.mark.parametrize("params, name", [
    ({}, "kind"), ({"kind": "tensile"}, "kind"), ({"kind": "step", "format": "xlsx"}, "format"),
    ({"kind": "step", "status": "ruptured"}, "status"),
    ({"kind": "step", "controller": "pid"}, "controller"), ({"kind": "step", "sample_id": 0}, "sample_id"),
    ({"kind": "step", "diameter_min_nm": -1}, "diameter_min_nm"), ({"kind": "step", "diameter_max_nm": "nan"}, "diameter_max_nm"),
    ({"kind": "step", "species": "m\u0000"}, "species"), ({"kind": "step", "label": "l" * 201}, "label"),
])
def test_a_bad_query_is_422_naming_the_parameter(app_client: Any, params: dict[str, Any], name: str) -> None:
    r = app_client.get("/api/results", params=params)
    assert r.status_code == 422 and locs(r) == [["query", name]], r.text


@pytest.fixture
def realistic_client(tmp_path: Path) -> Iterator[Any]:
    """`app_client` on the realistic twin: a fibril of each sample's geometry that yields and ruptures."""
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data", twin_model="realistic"))) as client:
        yield client


RAMP = {"kind": "ramp", "start_uN": 0.0, "preload_s": 0.2, "rate_uN_per_s": 1.5, "end_uN": 6.0}
"""A ramp to rupture: a 150 nm fibril of the realistic twin breaks near 1.6 µN, about 1 s into the ramp."""


def test_ramp_rows_are_the_ramps_figures_and_aborted_runs_only_when_asked(realistic_client: Any) -> None:
    c = realistic_client
    s = sample(c, "RAMP-1", species="rat", diameter_nm=150, length_um=50)
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": RAMP, "controller": {"kind": "auto"}})
    assert r.status_code == 201, r.text
    broken = wait_status(c, r.json()["id"], FINISHED, timeout=60)
    assert (broken["status"], broken["outcome"]) == ("completed", "ruptured"), broken["failure_reason"]
    a = broken["results"]["analysis"]
    assert a["kind"] == "ramp" and not a.get("error") and a["ruptured"], a
    # One rupture point, in the analysis (results version 4 keeps no second copy beside it).
    assert broken["results"].get("rupture") is None and a["rupture"]["seq"] == broken["stored_ticks"] - 1
    ruptured_event = next(e for e in broken["events"] if e["kind"] == "ruptured")
    assert ruptured_event["seq"] == a["rupture"]["seq"], "the break is found from the detector's tick"
    # A second ramp on a new fibril, aborted before it breaks: analysed, but no row unless asked for. (Another
    # length: the twin mounts a new fibril only for a new geometry, and the first one is broken.)
    s2 = sample(c, "RAMP-2", species="rat", diameter_nm=150, length_um=45)
    slow = {**RAMP, "rate_uN_per_s": 0.2}
    r2 = c.post("/api/runs", json={"sample_id": s2["id"], "protocol": slow, "controller": {"kind": "auto"}})
    assert r2.status_code == 201, r2.text
    wait_status(c, r2.json()["id"], {"running"}, timeout=10)
    time.sleep(1.5)
    ab = c.post(f"/api/runs/{r2.json()['id']}/abort")
    assert ab.status_code == 200, ab.text
    aborted = ab.json()
    aborted = wait_status(c, aborted["id"], FINISHED, timeout=10)
    assert aborted["status"] == "aborted" and not aborted["results"]["analysis"]["ruptured"]

    doc = c.get("/api/results", params={"kind": "ramp"}).json()
    assert [row["run_id"] for row in doc["rows"]] == [broken["id"]], "the aborted run is left out by default"
    assert _ids(c, kind="ramp", status="aborted") == [aborted["id"]]
    assert _ids(c, kind="ramp", status="any") == [broken["id"], aborted["id"]]
    assert _ids(c, kind="ramp", status="failed") == []
    row = doc["rows"][0]
    assert row["label"] == "RAMP-1" and row["outcome"] == "ruptured" and row["ruptured"] is True
    assert row["rate_uN_per_s"] == RAMP["rate_uN_per_s"]
    # The row holds the analysis in display units, under the names of the run's key results.
    want = {
        "modulus_MPa": a["modulus_pa"] / 1e6, "modulus_r2": a["modulus_r2"], "toe_strain_pct": a["toe_strain"] * 100,
        "yield_stress_MPa": a["yield_stress_pa"] / 1e6, "yield_strain_pct": a["yield_strain"] * 100,
        "ultimate_stress_MPa": a["ultimate_stress_pa"] / 1e6, "strain_at_break_pct": a["strain_at_break"] * 100,
        "toughness_MJ_per_m3": a["toughness_j_per_m3"] / 1e6, "rupture_force_uN": a["rupture"]["force_n"] * 1e6,
        "rupture_strain_pct": a["rupture"]["strain"] * 100,
    }
    for key, value in want.items():
        assert row[key] == pytest.approx(value, rel=1e-12), key
        assert broken["key_results"][key] == pytest.approx(value, rel=1e-12), key
    # The figures are a tensile test's: the break's stress is the force over the area, the strength at least that.
    area = 3.141592653589793 * (150e-9) ** 2 / 4
    assert a["stress_at_break_pa"] == pytest.approx(a["rupture"]["force_n"] / area, rel=1e-12)
    assert a["ultimate_stress_pa"] >= a["stress_at_break_pa"] > a["yield_stress_pa"] > 0
    assert 0 < a["toe_strain"] < a["yield_strain"] < a["strain_at_break"]
    table = list(csv.DictReader(io.StringIO(c.get("/api/results", params={"kind": "ramp", "format": "csv"}).text)))
    assert len(table) == 1 and table[0]["ruptured"] == "True" and table[0]["outcome"] == "ruptured"
    for key, value in want.items():
        assert float(table[0][key]) == pytest.approx(value, rel=1e-12), key
    # Redone on request from the stored ticks and the ruptured event: the same figures.
    again = c.post(f"/api/runs/{broken['id']}/analyze").json()["results"]["analysis"]
    for key in ("modulus_pa", "yield_stress_pa", "ultimate_stress_pa", "strain_at_break", "toughness_j_per_m3"):
        assert again[key] == a[key], key
    assert again["rupture"] == a["rupture"]


def test_a_runs_stress_and_modulus_carry_the_diameter_and_calibration_uncertainty(app_client: Any) -> None:
    """The sample's diameter ± and the selected record's K_c and force-sensitivity ± reach the results' `*_u` columns."""
    c = app_client
    record = {"rig_name": "twin", "calibrated_on": "2026-11-02", "kc_n_per_m": 5.0, "kc_uncertainty_n_per_m": 0.4,
              "kc_method": "thermal tune", "force_sensitivity_n_per_v": 1e-6,
              "force_sensitivity_uncertainty_n_per_v": 0.05e-6}
    assert c.post("/api/calibrations", json=record, params={"select": True}).status_code == 201
    s = sample(c, "U-1", diameter_nm=200, diameter_u_nm=20, diameter_method="AFM", length_um=50)
    assert (s["diameter_u_nm"], s["diameter_method"]) == (20, "AFM")
    run = _run(c, s["id"], step(step_uN=0.4))
    u = run["results"]["analysis"]["uncertainty"]
    assert u["inputs"]["stated"] == ["diameter", "kc", "force_sensitivity"]
    row = c.get("/api/results", params={"kind": "step"}).json()["rows"][0]
    assert (row["diameter_u_nm"], row["diameter_method"]) == (20, "AFM")
    # A force sensitivity given as it is: u(F)/F is its own 5 %; σ = F/A adds twice the diameter's 10 %.
    assert row["force_u_pct"] == pytest.approx(5.0)
    assert row["stress_step_u_MPa"] / row["stress_step_MPa"] == pytest.approx(math.hypot(0.05, 0.2), rel=1e-9)
    # The modulus adds the deflection's share through K_c: more than the stress's, by a term in u(K_c).
    rel_e = row["secant_modulus_u_MPa"] / row["secant_modulus_MPa"]
    assert rel_e > math.hypot(0.05, 0.2)
    assert row["strain_step_u_pct"] > 0
    # A creep's key results carry the uncertainty of its strain at the hold's end beside it.
    creep = _run(c, s["id"], {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.3, "hold_uN": 0.6, "ramp_s": 0.05,
                              "hold_s": 0.6})
    u_end = creep["results"]["analysis"]["uncertainty"]["strain_at_hold_end_u"]
    assert u_end > 0 and creep["key_results"]["creep_strain_end_u_pct"] == pytest.approx(100 * u_end)


@pytest.mark.parametrize("body, message", [
    ({"diameter_nm": 200, "diameter_u_nm": 200}, "less than the diameter"),
    ({"diameter_u_nm": 5}, "needs a diameter"),
    ({"diameter_nm": 200, "diameter_method": "caliper"}, "AFM"),
])
def test_a_diameter_uncertainty_that_cannot_be_is_422_saying_why(app_client: Any, body: dict[str, Any], message: str) -> None:
    r = app_client.post("/api/samples", json={"label": "bad-u", "length_um": 50, **body})
    assert r.status_code == 422 and message in r.text, r.text
    ok = sample(app_client, "good-u", diameter_nm=200, length_um=50)
    r = app_client.patch(f"/api/samples/{ok['id']}", json={"diameter_u_nm": 250})
    assert r.status_code == 422 and "less than the diameter" in r.text, r.text
