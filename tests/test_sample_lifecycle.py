"""The operator's test lifecycle, in-process (FastAPI's TestClient on a whole console, loop thread, SQLite file).

- A fibril that ruptures in a run is marked ruptured, and no further run on it starts (by hand,
  as a queue item, from a sequence file) unless the request says `allow_ruptured`; the run keeps
  that override. The operator can clear the mark.
- An e-stop pauses the running queue with the reason; re-arming starts nothing; resuming goes on.

The ruptures come from the realistic twin's own fibril (a 100 nm fibril breaks at σ_f = 100 MPa,
0.785 µN), pulled by a ramp, as in tests/test_safety_loop.py.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api import create_app
from app.client import Console as RemoteConsole
from app.sequences import SequenceFile
from tests.conftest import in_process_settings

RAMP = {"kind": "ramp", "start_uN": 0.1, "preload_s": 0.5, "rate_uN_per_s": 1.0, "end_uN": 2.0}
"""Breaks a 100 nm fibril (0.785 µN) about 0.7 s into the ramp."""
STEP = {"kind": "step", "preload_uN": 0.1, "step_uN": 0.2, "step_at_s": 0.2, "duration_s": 0.5}
PAPER_STEP = {"kind": "step", "duration_s": 1.0, "step_at_s": 0.4, "step_uN": 0.3}
FINISHED = {"completed", "aborted", "failed", "interrupted"}


@pytest.fixture
def realistic(tmp_path: Path) -> Iterator[TestClient]:
    """A console on the realistic twin, whose fibril creeps, yields and breaks."""
    with TestClient(create_app(in_process_settings(tmp_path / "data", twin_model="realistic"))) as client:
        yield client


def _wait(fetch: Any, done: Any, timeout: float = 30.0, what: str = "") -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        doc = fetch()
        if done(doc):
            return doc  # type: ignore[no-any-return]
        time.sleep(0.05)
    raise AssertionError(f"{what} still {doc}")


def _queue(c: TestClient, qid: int, statuses: set[str], timeout: float = 30.0) -> dict[str, Any]:
    return _wait(lambda: c.get(f"/api/queue/{qid}").json(), lambda q: q["status"] in statuses, timeout, f"queue {qid}")


def _item(c: TestClient, qid: int, pos: int, statuses: set[str], timeout: float = 30.0) -> dict[str, Any]:
    return _wait(lambda: c.get(f"/api/queue/{qid}").json(), lambda q: q["items"][pos]["status"] in statuses, timeout,
                 f"item {pos} of queue {qid}")


def _run(c: TestClient, run_id: int, timeout: float = 30.0) -> dict[str, Any]:
    return _wait(lambda: c.get(f"/api/runs/{run_id}").json(), lambda r: r["status"] in FINISHED, timeout, f"run {run_id}")


def _t(s: str) -> float:
    return datetime.fromisoformat(s.replace("Z", "+00:00")).timestamp()


def test_a_ruptured_sample_takes_no_further_run_unless_the_operator_overrides(realistic: TestClient) -> None:
    c = realistic
    sid = c.post("/api/samples", json={"label": "thin-01", "diameter_nm": 100, "length_um": 50}).json()["id"]
    assert c.get(f"/api/samples/{sid}").json()["ruptured"] is False
    # A queue: the ramp breaks the fibril; the step after it on the same sample must not start.
    qid = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": RAMP},
                                                {"sample_id": sid, "protocol": STEP}]}).json()["id"]
    q = _queue(c, qid, {"completed", "failed", "cancelled"}, timeout=40)
    broke = c.get(f"/api/runs/{q['items'][0]['run_id']}").json()
    assert broke["status"] == "completed" and broke["outcome"] == "ruptured", broke["failure_reason"]
    assert q["items"][1]["status"] == "failed" and q["items"][1]["run_id"] is None
    assert "ruptured" in q["items"][1]["error"] and "allow_ruptured" in q["items"][1]["error"]
    assert q["status"] == "failed"  # stop_on_failure, the default

    sample = c.get(f"/api/samples/{sid}").json()
    assert sample["ruptured"] is True and sample["ruptured_run_id"] == broke["id"]
    assert abs(_t(sample["ruptured_at"]) - _t(broke["ended_at"])) < 1.0

    # By hand: 409, the message says why and names both ways past it; nothing is stored.
    n_runs, n_queues = len(c.get("/api/runs").json()), len(c.get("/api/queue").json())
    r = c.post("/api/runs", json={"sample_id": sid, "protocol": STEP})
    assert r.status_code == 409, r.text
    msg = r.json()["detail"]
    assert f"run {broke['id']}" in msg and "allow_ruptured: true" in msg and f"PATCH /api/samples/{sid}" in msg
    # A queue (as a sequence file becomes one): refused at creation, naming the item.
    other = c.post("/api/samples", json={"label": "thick-01", "diameter_nm": 200, "length_um": 50}).json()["id"]
    r = c.post("/api/queue", json={"items": [{"sample_id": other, "protocol": STEP}, {"sample_id": sid, "protocol": STEP}]})
    assert r.status_code == 409 and r.json()["detail"].startswith("items.1: ") and "allow_ruptured" in r.json()["detail"]
    seq = SequenceFile.model_validate({"runs": [{"protocol": STEP}]})
    body = RemoteConsole("http://unused").queue_body(seq, sample=sid).model_dump(mode="json", exclude_none=True)
    r = c.post("/api/queue", json=body)
    assert r.status_code == 409 and "allow_ruptured" in r.json()["detail"]
    assert len(c.get("/api/runs").json()) == n_runs and len(c.get("/api/queue").json()) == n_queues
    # The override is a plain boolean field; a misspelt one is refused, not ignored.
    assert c.post("/api/runs", json={"sample_id": sid, "protocol": STEP, "allow_rupture": True}).status_code == 422
    assert c.post("/api/runs", json={"sample_id": sid, "protocol": STEP, "allow_ruptured": "maybe"}).status_code == 422

    # A sequence file that says allow_ruptured runs, and the run keeps the override.
    seq = SequenceFile.model_validate({"runs": [{"protocol": STEP, "allow_ruptured": True}]})
    body = RemoteConsole("http://unused").queue_body(seq, sample=sid).model_dump(mode="json", exclude_none=True)
    r = c.post("/api/queue", json=body)
    assert r.status_code == 201, r.text
    assert r.json()["items"][0]["allow_ruptured"] is True
    q = _queue(c, r.json()["id"], {"completed", "failed", "cancelled"})
    run = _run(c, q["items"][0]["run_id"])
    override = [e for e in run["events"] if e["kind"] == "override"]
    assert len(override) == 1 and override[0]["data"]["ruptured_run_id"] == broke["id"]
    assert run["sample"]["ruptured_run_id"] == broke["id"]

    # The operator judges the fibril intact: the mark goes, runs start without an override.
    assert c.patch(f"/api/samples/{sid}", json={"ruptured": "no"}).status_code == 422
    assert c.get(f"/api/samples/{sid}").json()["ruptured"] is True  # the refused PATCH changed nothing
    cleared = c.patch(f"/api/samples/{sid}", json={"ruptured": False}).json()
    assert cleared["ruptured"] is False and cleared["ruptured_at"] is None and cleared["ruptured_run_id"] is None
    r = c.post("/api/runs", json={"sample_id": sid, "protocol": STEP})
    assert r.status_code == 201, r.text
    run = _run(c, r.json()["id"])
    assert not [e for e in run["events"] if e["kind"] == "override"] and run["sample"]["ruptured_at"] is None


def test_marking_a_sample_ruptured_by_hand_refuses_its_runs(app_client: TestClient) -> None:
    c = app_client
    sid = c.post("/api/samples", json={"label": "seen-broken", "length_um": 50}).json()["id"]
    marked = c.patch(f"/api/samples/{sid}", json={"ruptured": True}).json()
    assert marked["ruptured"] is True and marked["ruptured_run_id"] is None
    r = c.post("/api/runs", json={"sample_id": sid, "protocol": PAPER_STEP})
    assert r.status_code == 409 and "by the operator" in r.json()["detail"]
    assert c.get("/api/runs").json() == []


def _estopped_queue(c: TestClient, stop_on_failure: bool) -> tuple[int, int]:
    sid = c.post("/api/samples", json={"label": f"E-{stop_on_failure}", "length_um": 50}).json()["id"]
    qid = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": {**PAPER_STEP, "duration_s": 3.0}},
                                                {"sample_id": sid, "protocol": PAPER_STEP},
                                                {"sample_id": sid, "protocol": PAPER_STEP}],
                                      "rest_s": 0.3, "stop_on_failure": stop_on_failure}).json()["id"]
    q = _item(c, qid, 0, {"running"})
    time.sleep(0.6)
    assert c.post("/api/rig/estop").status_code == 200
    return qid, q["items"][0]["run_id"]


@pytest.mark.parametrize("stop_on_failure", [True, False])
def test_an_estop_pauses_the_queue_and_rearming_starts_nothing(app_client: TestClient, stop_on_failure: bool) -> None:
    c = app_client
    qid, first = _estopped_queue(c, stop_on_failure)
    q = c.get(f"/api/queue/{qid}").json()
    # Paused as soon as the e-stop is answered, with the reason stored on the queue.
    assert q["status"] == "paused" and q["reason"].startswith("e-stop"), q
    assert _run(c, first)["outcome"] == "estop"
    q = _item(c, qid, 0, {"aborted"})
    assert q["status"] == "paused" and [i["status"] for i in q["items"][1:]] == ["pending", "pending"]
    # The queue let go of the rig; resuming while the rig is e-stopped is refused.
    r = c.post(f"/api/queue/{qid}/resume")
    assert r.status_code == 409 and "re-arm" in r.json()["detail"]

    assert c.post("/api/rig/rearm").status_code == 200
    _wait(lambda: c.get("/api/rig").json(), lambda s: s["rig"]["state"] == "idle", 5.0, "rig")
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:  # nothing starts by itself after the re-arm
        assert [r["id"] for r in c.get("/api/runs").json()] == [first]
        assert c.get("/api/rig").json()["rig"]["state"] == "idle"
        time.sleep(0.1)
    q = c.get(f"/api/queue/{qid}").json()
    assert q["status"] == "paused" and q["items"][1]["status"] == "pending"

    resumed_at = time.time()
    q = c.post(f"/api/queue/{qid}/resume").json()
    assert q["status"] == "running" and q["reason"] is None
    q = _queue(c, qid, {"completed", "failed", "cancelled"})
    assert q["status"] == "completed" and [i["status"] for i in q["items"]] == ["aborted", "completed", "completed"]
    second = c.get(f"/api/runs/{q['items'][1]['run_id']}").json()
    # A normal resume: the piezo goes back to the start position, then the queue rests before the next start.
    assert _t(second["started_at"]) - resumed_at >= 0.3


def test_an_estop_during_the_rest_pauses_the_queue_too(app_client: TestClient) -> None:
    c = app_client
    sid = c.post("/api/samples", json={"label": "rest", "length_um": 50}).json()["id"]
    qid = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": PAPER_STEP}] * 2, "rest_s": 2.0}).json()["id"]
    _item(c, qid, 0, {"completed"}, timeout=20)
    assert c.post("/api/rig/estop").status_code == 200
    q = c.get(f"/api/queue/{qid}").json()
    assert q["status"] == "paused" and q["reason"].startswith("e-stop")
    _wait(lambda: c.get("/api/rig").json(), lambda s: s["rig"]["state"] == "estopped", 5.0, "rig")
    assert c.post("/api/rig/rearm").status_code == 200
    time.sleep(2.5)  # past the rest the queue had left
    assert len(c.get("/api/runs").json()) == 1 and c.get(f"/api/queue/{qid}").json()["items"][1]["status"] == "pending"
