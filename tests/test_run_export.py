"""Exports that stand alone: CSV, JSON and Parquet of a run, with its metadata, read back with pandas.

Each export streams from the run's chunks; its numbers are checked against the ticks read straight
from the database and scaled here (the same formatting as the export before it streamed: seq as an
integer, the rest `%.9g`), its metadata against the run's own records.
"""

from __future__ import annotations

import io
import json
import math
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from api_util import sample
from app.loop import COL, DISPLAY_COLUMNS
from app.runs.data import read_rows
from conftest import wait_status

CALIBRATION = {"rig_name": "twin", "calibrated_on": "2026-11-02", "kc_n_per_m": 4.0, "kc_uncertainty_n_per_m": 0.2,
               "kc_method": "thermal tune", "force_sensitivity_n_per_v": 1e-6}
DIAMETER_NM, LENGTH_UM = 180.0, 40.0
TICK_NAMES = [c[0] for c in DISPLAY_COLUMNS]


@pytest.fixture()
def stored_run(db_app_client: Any) -> tuple[Any, dict[str, Any], np.ndarray]:
    c = db_app_client
    cal = c.post("/api/calibrations", json=CALIBRATION, params={"select": True})
    assert cal.status_code == 201, cal.text
    s = sample(c, "exported fibril", diameter_nm=DIAMETER_NM, length_um=LENGTH_UM, species="rat", tissue="tail tendon")
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": {
        "kind": "step", "preload_uN": 0.1, "step_uN": 0.4, "step_at_s": 0.2, "duration_s": 0.6}})
    assert r.status_code == 201, r.text
    run = wait_status(c, r.json()["id"], {"completed", "aborted", "failed"})
    assert run["status"] == "completed", run
    rows = read_rows(c.app.state.console.sessions, run["id"])
    assert rows.shape[0] == run["stored_ticks"] > 500
    return c, run, rows


def _expected(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The export's columns from the stored SI rows, scaled by hand."""
    area_m2 = math.pi * (DIAMETER_NM * 1e-9) ** 2 / 4
    out = {name: rows[:, COL[col]] * k for name, col, k in DISPLAY_COLUMNS}
    out["strain_pct"] = rows[:, COL["strain"]] * 100
    out["stress_MPa"] = rows[:, COL["f_n"]] / area_m2 / 1e6
    return out


def _csv_metadata(text: str) -> dict[str, Any]:
    meta = {}
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        key, _, value = line[2:].partition(": ")
        meta[key] = json.loads(value)
    return meta


def test_streamed_csv_has_the_numbers_of_the_whole_table_export(stored_run: Any) -> None:
    c, run, rows = stored_run
    text = c.get(f"/api/runs/{run['id']}/data").text
    body = [line for line in text.splitlines() if not line.startswith("#")]
    assert body[0].split(",")[:11] == TICK_NAMES
    # The CSV before it streamed: the whole table built at once, seq as an integer, the rest %.9g.
    table = np.column_stack([rows[:, COL[col]] * k for _, col, k in DISPLAY_COLUMNS])
    buf = io.StringIO()
    np.savetxt(buf, table[:, 1:], delimiter=",", fmt="%.9g")
    old = [f"{int(s)},{line}" for s, line in zip(table[:, 0], buf.getvalue().splitlines())]
    assert [",".join(line.split(",")[:11]) for line in body[1:]] == old, "the tick columns, byte for byte"


def test_json_and_parquet_hold_the_stored_numbers(stored_run: Any, tmp_path: Any) -> None:
    c, run, rows = stored_run
    want = _expected(rows)
    doc = c.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()
    assert doc["columns"] == TICK_NAMES + ["strain_pct", "stress_MPa"] and doc["n"] == rows.shape[0]
    for name, col in want.items():
        np.testing.assert_array_equal(np.asarray(doc["data"][name], dtype=float), col, err_msg=name)
    r = c.get(f"/api/runs/{run['id']}/data", params={"format": "parquet"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/vnd.apache.parquet"
    assert f'filename="run-{run["id"]}.parquet"' in r.headers["content-disposition"]
    path = tmp_path / "run.parquet"
    path.write_bytes(r.content)
    table = pq.read_table(path)
    assert table.column_names == doc["columns"] and table.schema.field("seq").type == "int64"
    assert table.schema.field("f_uN").metadata[b"unit"] == "µN".encode()
    for name, col in want.items():
        np.testing.assert_array_equal(table.column(name).to_numpy(), col, err_msg=name)


def test_round_trip_through_pandas_gives_the_database_numbers_and_metadata(stored_run: Any, tmp_path: Any) -> None:
    c, run, rows = stored_run
    want = _expected(rows)
    text = c.get(f"/api/runs/{run['id']}/data", params={"format": "csv"}).text
    (tmp_path / "run.csv").write_text(text)
    (tmp_path / "run.parquet").write_bytes(c.get(f"/api/runs/{run['id']}/data", params={"format": "parquet"}).content)
    from_csv = pd.read_csv(tmp_path / "run.csv", comment="#")
    from_parquet = pd.read_parquet(tmp_path / "run.parquet")
    assert list(from_csv.columns) == list(from_parquet.columns) == list(want)
    assert from_csv["seq"].dtype == from_parquet["seq"].dtype == np.int64
    for name, col in want.items():
        np.testing.assert_array_equal(from_parquet[name].to_numpy(), col, err_msg=name)
        np.testing.assert_allclose(from_csv[name].to_numpy(), col, rtol=5e-9, atol=0, err_msg=name)  # 9 digits
    # The same metadata in all three, and it is the run's own.
    meta_csv = _csv_metadata(text)
    meta_parquet = json.loads(pq.read_schema(tmp_path / "run.parquet").metadata[b"fibril"])
    meta_json = c.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()["metadata"]
    assert meta_csv == meta_parquet == meta_json
    m = meta_csv
    used = run["rig"]["calibration_in_use"]
    started = next(e for e in run["events"] if e["kind"] == "started")["data"]
    assert m["run"]["id"] == run["id"] and m["run"]["kind"] == "step" and m["run"]["status"] == "completed"
    assert m["run"]["period_s"] == run["period_s"] and m["run"]["stored_ticks"] == rows.shape[0]
    assert m["sample"]["label"] == "exported fibril" and m["sample"]["species"] == "rat"
    assert m["sample"]["diameter_nm"] == pytest.approx(DIAMETER_NM, rel=1e-12)
    assert m["strain_reference"]["L0_um"] == pytest.approx(LENGTH_UM, rel=1e-12)
    assert m["strain_reference"]["x_p0_um"] == pytest.approx(started["x_p0_m"] * 1e6, rel=1e-12)
    assert m["strain_reference"]["f0_uN"] == pytest.approx(started["f0_n"] * 1e6, rel=1e-12, abs=1e-12)
    assert m["calibration"]["source"] == "record" and m["calibration"]["id"] == used["id"]
    assert m["calibration"]["kc_n_per_m"] == 4.0 and m["calibration"]["kc_uncertainty_n_per_m"] == 0.2
    assert m["calibration"]["kc_method"] == "thermal tune" and m["calibration"]["calibrated_on"] == "2026-11-02"
    assert m["force_zero"]["tare_subtracted_uN"] == 0.0
    assert m["stress"]["area_um2"] == pytest.approx(math.pi * (DIAMETER_NM / 1000) ** 2 / 4, rel=1e-12)
    assert m["protocol"] == run["protocol"] and m["controller"]["kind"] == run["controller_kind"]
    assert m["analysis_version"] == run["results"]["analysis"]["version"]
    assert m["results_version"] == run["results"]["version"] and m["console_version"]
    assert [col["name"] for col in m["columns"]] == list(want)
    assert {col["name"]: col["unit"] for col in m["columns"]}["stress_MPa"] == "MPa"


def test_the_strain_in_percent_is_the_pages_figure(stored_run: Any) -> None:
    c, run, rows = stored_run
    doc = c.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()
    pct = np.asarray(doc["data"]["strain_pct"])
    assert np.max(pct) == pytest.approx(run["results"]["max_strain"] * 100, rel=1e-12)


def test_a_windowed_decimated_parquet_is_the_json_view(stored_run: Any, tmp_path: Any) -> None:
    c, run, _ = stored_run
    params = {"t0_s": 0.1, "t1_s": 0.5, "max_points": 100}
    doc = c.get(f"/api/runs/{run['id']}/data", params={"format": "json", **params}).json()
    assert doc["window"]["decimated"] and doc["n"] <= 100
    path = tmp_path / "w.parquet"
    path.write_bytes(c.get(f"/api/runs/{run['id']}/data", params={"format": "parquet", **params}).content)
    df = pd.read_parquet(path)
    assert len(df) == doc["n"]
    for name in doc["columns"]:
        np.testing.assert_array_equal(df[name].to_numpy(), np.asarray(doc["data"][name], dtype=df[name].dtype), err_msg=name)
    assert json.loads(pq.read_schema(path).metadata[b"fibril"])["window"] == doc["window"]


def test_a_sample_without_diameter_exports_nan_stress_and_says_why(db_app_client: Any, tmp_path: Any) -> None:
    c = db_app_client
    s = sample(c, "no diameter", length_um=LENGTH_UM)
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": {
        "kind": "step", "preload_uN": 0.1, "step_uN": 0.2, "step_at_s": 0.1, "duration_s": 0.2}})
    assert r.status_code == 201, r.text
    run = wait_status(c, r.json()["id"], {"completed", "aborted", "failed"})
    text = c.get(f"/api/runs/{run['id']}/data").text
    assert _csv_metadata(text)["stress"] == {"area_um2": None, "formula": "none: the sample has no diameter"}
    df = pd.read_csv(io.StringIO(text), comment="#")
    assert len(df) == run["stored_ticks"] and df["stress_MPa"].isna().all() and df["f_uN"].notna().all()
