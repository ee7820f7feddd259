"""The twin faster than real time (FIBRIL_TWIN_TIME_SCALE): the console's whole path at that pace, every tick kept.

A creep of 12.1 s of virtual time runs at ten times real time, through the loop (as a thread of the
console, and in its own process), the ring, the recorder, the database and the live hub: the run
must store every tick in order, the live stream must carry every one, and the run must take a
fraction of its virtual length. A real rig refuses the setting.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from app.runs.data import read_rows
from conftest import in_process_settings, start_server, wait_status

SCALE = 10.0
CREEP = {"kind": "creep", "preload_uN": 0.2, "preload_s": 1.0, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 8.0,
         "recovery_s": 3.0}
VIRTUAL_S = 12.1  # preload, ramp up, hold, ramp down, recovery


def _start(c: Any) -> int:
    s = c.post("/api/samples", json={"label": "fast creep", "diameter_nm": 200.0, "length_um": 50.0})
    assert s.status_code == 201, s.text
    r = c.post("/api/runs", json={"sample_id": s.json()["id"], "protocol": CREEP})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _every_tick_in_order(run: dict[str, Any], rows: np.ndarray) -> None:
    assert run["status"] == "completed", run.get("failure_reason")
    n = run["expected_ticks"]
    approach = (run["rig"].get("approach") or {}).get("ticks", 0)  # the gentle start's ramp comes first
    assert n == round(VIRTUAL_S / run["period_s"]) + approach
    assert run["stored_ticks"] == n == rows.shape[0]
    np.testing.assert_array_equal(rows[:, 0], np.arange(n))
    np.testing.assert_array_equal(rows[:, 1], (np.arange(n) - approach) * run["period_s"])  # the approach at t < 0
    # the twin's physics ran tick by tick: the hold force is held (its mean within 2 % of the command)
    hold = (rows[:, 1] > 2.0) & (rows[:, 1] < 9.0)
    assert np.mean(rows[hold, 3]) == pytest.approx(0.8e-6, rel=0.02)


def test_the_loop_thread_on_a_virtual_clock_keeps_every_tick(tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data", twin_time_scale=SCALE))) as c:
        live: dict[int, float] = {}
        with c.websocket_connect("/ws/live") as ws:
            assert ws.receive_json()["type"] == "state"
            t0 = time.monotonic()
            run_id = _start(c)
            gaps = []
            while True:
                frame = ws.receive_json()
                if frame["type"] == "ticks" and frame["run_id"] == run_id:
                    live.update({frame["seq0"] + i: f for i, f in enumerate(frame["f_uN"])})
                elif frame["type"] == "gap":
                    gaps.append(frame)
                elif frame["type"] == "run" and frame.get("run_id") == run_id and frame["event"] in ("completed", "aborted", "failed"):
                    break
            wall_s = time.monotonic() - t0
        run = wait_status(c, run_id, {"completed", "aborted", "failed"})
        rows = read_rows(c.app.state.console.sessions, run_id)
    _every_tick_in_order(run, rows)
    assert wall_s < VIRTUAL_S / 2, f"{VIRTUAL_S} s of virtual time took {wall_s:.1f} s"
    # the live hub carried every tick, with the stored force
    assert gaps == [] and sorted(live) == list(range(run["stored_ticks"]))
    np.testing.assert_allclose([live[k] for k in range(rows.shape[0])], rows[:, 3] * 1e6, rtol=1e-12)


def test_the_loop_process_on_a_virtual_clock_keeps_every_tick(tmp_path: Path) -> None:
    srv = start_server(tmp_path / "data", {"FIBRIL_TWIN_TIME_SCALE": str(SCALE)})
    try:
        with srv.client() as c:
            t0 = time.monotonic()
            run_id = _start(c)
            run = wait_status(c, run_id, {"completed", "aborted", "failed"}, timeout=60)
            wall_s = time.monotonic() - t0
            doc = c.get(f"/api/runs/{run_id}/data", params={"format": "json"}).json()
    finally:
        srv.stop()
    d = doc["data"]
    rows = np.column_stack([d["seq"], d["t_s"], d["f_cmd_uN"], np.asarray(d["f_uN"]) * 1e-6])
    _every_tick_in_order(run, rows)
    assert wall_s < VIRTUAL_S / 2, f"{VIRTUAL_S} s of virtual time took {wall_s:.1f} s"


def test_a_real_rig_refuses_the_time_scale(tmp_path: Path) -> None:
    from app.settings import Settings

    with pytest.raises(ValidationError, match="only the twin"):
        Settings(data_dir=tmp_path, rig_backend="gcs", twin_time_scale=10)
    with pytest.raises(ValidationError, match="greater than or equal to 1"):
        Settings(data_dir=tmp_path, twin_time_scale=0.5)
    assert Settings(data_dir=tmp_path, rig_backend="gcs", twin_time_scale=1).twin_time_scale == 1.0
