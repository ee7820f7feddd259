"""The tick columns are defined once: what GET /api/ticks/columns serves is what a live frame and an export carry."""

from __future__ import annotations

import csv
import io
import time
from typing import Any

import numpy as np

from app.loop import COLUMNS


def _sample_and_step(client: Any) -> int:
    sample = client.post("/api/samples", json={"label": "columns", "diameter_nm": 200.0, "length_um": 50.0}).json()
    run = client.post("/api/runs", json={"sample_id": sample["id"], "protocol": {
        "kind": "step", "step_uN": 0.5, "step_at_s": 0.1, "duration_s": 0.4}})
    assert run.status_code == 201, run.text
    run_id: int = run.json()["id"]
    deadline = time.monotonic() + 30
    while client.get(f"/api/runs/{run_id}").json()["status"] not in ("completed", "aborted", "failed"):
        assert time.monotonic() < deadline, "the run did not end"
        time.sleep(0.05)
    return run_id


def test_the_served_table_names_every_column_with_its_unit_and_scale(app_client: Any) -> None:
    table = app_client.get("/api/ticks/columns").json()
    assert [c["si_column"] for c in table] == list(COLUMNS), "one display column per SI column, in the row's order"
    by_name = {c["name"]: c for c in table}
    assert by_name["f_uN"] == {"name": "f_uN", "si_column": "f_n", "scale_from_si": 1e6, "unit": "µN"}
    assert by_name["late_us"]["unit"] == "µs" and by_name["strain"]["unit"] == ""


def test_a_live_frame_and_the_exports_carry_exactly_the_served_columns(app_client: Any) -> None:
    table = app_client.get("/api/ticks/columns").json()
    names = [c["name"] for c in table]
    live_f: dict[int, float] = {}
    with app_client.websocket_connect("/ws/live") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "state" and hello["columns"] == table, "the page gets the table in its first frame"
        run_id = _sample_and_step(app_client)
        n = app_client.get(f"/api/runs/{run_id}").json()["stored_ticks"]
        frame_keys: set[str] = set()
        while len(live_f) < n:
            frame = ws.receive_json()
            if frame["type"] == "ticks" and frame["run_id"] == run_id:
                frame_keys = set(frame) - {"type", "run_id", "seq0", "n"}
                live_f.update({frame["seq0"] + i: v for i, v in enumerate(frame["f_uN"])})
    assert frame_keys == set(names) - {"seq"}, "a live frame: every served column but seq (given as seq0)"

    export = app_client.get(f"/api/runs/{run_id}/data")
    assert export.status_code == 200, export.text
    rows = [r for r in csv.reader(io.StringIO(export.text)) if not (r and r[0].startswith("#"))]  # the metadata header
    derived = ["strain_pct", "stress_MPa"]  # the exports' columns after the tick table's
    assert rows[0] == names + derived
    assert app_client.get(f"/api/runs/{run_id}/data", params={"format": "json"}).json()["columns"] == names + derived
    body = np.array([[float(v) for v in r] for r in rows[1:] if r])
    assert body.shape[0] == n > 300
    # The live hub and the export each scale the stored SI ticks by the table: they agree tick by tick.
    seq, f_uN = body[:, names.index("seq")].astype(int), body[:, names.index("f_uN")]
    assert np.allclose(f_uN, [live_f[k] for k in seq], rtol=1e-8, atol=0)
    assert np.all(np.abs(f_uN).max() > 0.1), "a 0.5 µN step shows in µN"
