"""The run queue over a real server: order, rests, pause, cancel, restart mid-queue.

What a queue is stored as, the refusals of bad queues and the 409s of pause / resume / cancel are tested in
process in tests/test_api_queue.py.
"""

from __future__ import annotations

import signal
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from tests.conftest import ServerProcess, start_server

STEP = {"kind": "step", "duration_s": 1.0, "step_at_s": 0.4, "step_uN": 0.3}


def _sample(c: httpx.Client, label: str = "Q1") -> int:
    return int(c.post("/api/samples", json={"label": label, "length_um": 50}).json()["id"])


def _wait_queue(c: httpx.Client, qid: int, statuses: set[str], timeout: float = 40.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        q = c.get(f"/api/queue/{qid}").json()
        if q["status"] in statuses:
            return q  # type: ignore[no-any-return]
        time.sleep(0.1)
    raise AssertionError(f"queue {qid} still {q['status']}")


def _wait_item(c: httpx.Client, qid: int, position: int, statuses: set[str], timeout: float = 20.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        q = c.get(f"/api/queue/{qid}").json()
        if q["items"][position]["status"] in statuses:
            return q  # type: ignore[no-any-return]
        time.sleep(0.05)
    raise AssertionError(f"item {position} of queue {qid} is {q['items'][position]['status']}")


def _ticks_complete(c: httpx.Client, run_id: int) -> int:
    doc = c.get(f"/api/runs/{run_id}/data", params={"format": "json"}).json()
    seq = np.asarray(doc["data"]["seq"])
    np.testing.assert_array_equal(seq, np.arange(seq.size))
    run = c.get(f"/api/runs/{run_id}").json()
    assert seq.size == run["stored_ticks"]
    return int(seq.size)


def _t(s: str) -> float:
    return datetime.fromisoformat(s.replace("Z", "+00:00")).timestamp()


def test_three_runs_complete_in_order_with_rests_and_the_rig_is_held(server: ServerProcess) -> None:
    with server.client() as c:
        sid = _sample(c)
        r = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": STEP}] * 3, "rest_s": 0.6})
        assert r.status_code == 201, r.text
        qid = r.json()["id"]
        _wait_item(c, qid, 0, {"running"})
        busy = c.post("/api/runs", json={"sample_id": sid, "protocol": STEP})
        assert busy.status_code == 409 and f"queue {qid}" in busy.json()["detail"]
        q = _wait_queue(c, qid, {"completed", "failed", "cancelled"})
        reasons = [(i["status"], i["error"], i["run_id"] and c.get(f"/api/runs/{i['run_id']}").json()["failure_reason"])
                   for i in q["items"]]
        assert q["status"] == "completed", reasons
        assert [i["status"] for i in q["items"]] == ["completed"] * 3
        runs = [c.get(f"/api/runs/{i['run_id']}").json() for i in q["items"]]
        assert [r["id"] for r in runs] == sorted(r["id"] for r in runs)
        for a, b in zip(runs, runs[1:]):
            assert _t(b["started_at"]) - _t(a["ended_at"]) >= 0.6
        for run in runs:
            assert _ticks_complete(c, run["id"]) == 1000 + run["rig"]["approach"]["ticks"] == run["expected_ticks"]
        # After the last run too the fibril is unloaded (the last step held 0.3 µN). The paper's linear
        # fibril, lengthened by its plastic extension (eq. 19), even pushes a little at the start position.
        time.sleep(1.0)
        rig = c.get("/api/rig").json()["rig"]
        assert rig["state"] == "idle" and rig["force_uN"] < 0.05
        # The queue let go of the rig.
        assert c.post("/api/runs", json={"sample_id": sid, "protocol": STEP}).status_code == 201


def test_pause_lets_the_current_run_finish_and_starts_nothing_until_resumed(server: ServerProcess) -> None:
    with server.client() as c:
        sid = _sample(c)
        qid = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": STEP}] * 2}).json()["id"]
        _wait_item(c, qid, 0, {"running"})
        assert c.post(f"/api/queue/{qid}/pause").json()["status"] == "paused"
        q = _wait_item(c, qid, 0, {"completed"})
        time.sleep(1.5)
        q = c.get(f"/api/queue/{qid}").json()
        assert q["status"] == "paused" and q["items"][1]["status"] == "pending"
        assert c.post(f"/api/queue/{qid}/pause").status_code == 409
        assert c.post(f"/api/queue/{qid}/resume").json()["status"] == "running"
        assert _wait_queue(c, qid, {"completed", "failed"})["status"] == "completed"


def test_cancel_aborts_the_running_run_keeps_its_ticks_and_cancels_the_rest(server: ServerProcess) -> None:
    long_step = {**STEP, "duration_s": 10.0}
    with server.client() as c:
        sid = _sample(c)
        qid = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": long_step}] * 3}).json()["id"]
        q = _wait_item(c, qid, 0, {"running"})
        time.sleep(0.8)
        q = c.post(f"/api/queue/{qid}/cancel").json()
        assert q["status"] == "cancelled"
        # The answer already shows the aborted run, not a stale "running".
        assert [i["status"] for i in q["items"]] == ["aborted", "cancelled", "cancelled"]
        run = c.get(f"/api/runs/{q['items'][0]['run_id']}").json()
        assert run["status"] == "aborted" and "cancelled" in run["failure_reason"]
        assert 500 < _ticks_complete(c, run["id"]) < 10_000
        assert c.post(f"/api/queue/{qid}/resume").status_code == 409


def test_a_restart_mid_queue_pauses_it_interrupts_the_running_run_and_keeps_pending(tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = start_server(data)
    with srv.client() as c:
        sid = _sample(c)
        items = [{"sample_id": sid, "protocol": {**STEP, "duration_s": 6.0}}, {"sample_id": sid, "protocol": STEP}]
        qid = c.post("/api/queue", json={"items": items}).json()["id"]
        _wait_item(c, qid, 0, {"running"})
        time.sleep(1.0)
    srv.proc.send_signal(signal.SIGKILL)
    srv.proc.wait(10)
    srv2 = start_server(data, port=srv.port)
    try:
        with srv2.client() as c:
            q = c.get(f"/api/queue/{qid}").json()
            assert q["status"] == "paused" and "restarted" in q["reason"], q
            assert [i["status"] for i in q["items"]] == ["interrupted", "pending"]
            first = q["items"][0]["run_id"]
            assert c.get(f"/api/runs/{first}").json()["status"] == "interrupted"
            kept = _ticks_complete(c, first)
            assert kept > 700
            time.sleep(0.5)
            assert c.get(f"/api/queue/{qid}").json()["items"][1]["status"] == "pending"
            assert c.post(f"/api/queue/{qid}/resume").status_code == 200
            q = _wait_queue(c, qid, {"completed", "failed"})
            # The interrupted run was not completed, but the queue was resumed by hand: the rest runs.
            assert q["items"][1]["status"] == "completed"
            assert _ticks_complete(c, first) == kept
    finally:
        srv2.stop()
