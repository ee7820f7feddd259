"""/api/queue in process (`app_client`): what a queue is stored as, refusals that store nothing, and which of
pause / resume / cancel each state allows (409 otherwise, the queue unchanged).

A run by hand holds the rig in these tests, so no queue item starts; the queue's running order, rests and a
restart mid-queue are tested over a real server in tests/test_queue.py.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from api_util import FINISHED, locs, sample, step, stored
from conftest import wait_status

STEP = {"kind": "step", "duration_s": 1.0, "step_at_s": 0.4, "step_uN": 0.3}


def _wait_queue(c: Any, qid: int, status: str, timeout: float = 10.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        q = c.get(f"/api/queue/{qid}").json()
        if q["status"] == status:
            return q  # type: ignore[no-any-return]
        assert time.monotonic() < deadline, f"queue {qid} is {q['status']}, not {status}"
        time.sleep(0.02)


@pytest.fixture
def rig_busy(app_client: Any) -> Iterator[dict[str, Any]]:
    """A 30 s run by hand on sample "on the rig": queues wait behind it; it is aborted at the end."""
    s = sample(app_client, "on the rig", length_um=50.0)
    r = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step(duration_s=30.0)})
    assert r.status_code == 201, r.text
    run = wait_status(app_client, r.json()["id"], {"running"}, timeout=10)
    yield run
    for q in app_client.get("/api/queue").json():
        if q["status"] in ("pending", "running", "paused"):
            app_client.post(f"/api/queue/{q['id']}/cancel")
    app_client.post(f"/api/runs/{run['id']}/abort")
    wait_status(app_client, run["id"], FINISHED)


def test_a_queue_is_stored_as_sent_and_read_back(app_client: Any, rig_busy: dict[str, Any]) -> None:
    a = sample(app_client, "queue-A", length_um=50.0)
    b = sample(app_client, "queue-B", length_um=60.0)
    saved = app_client.post("/api/protocols", json={"name": "creep", "protocol": {"kind": "creep", "hold_s": 0.5}}).json()
    body = {"name": "two fibrils", "rest_s": 2.5, "stop_on_failure": False, "items": [
        {"sample_id": a["id"], "protocol": STEP, "controller": {"kind": "2dof"}},
        {"sample_id": b["id"], "protocol_id": saved["id"]}]}
    r = app_client.post("/api/queue", json=body)
    assert r.status_code == 201, r.text
    q = r.json()
    assert (q["name"], q["rest_s"], q["stop_on_failure"]) == ("two fibrils", 2.5, False)
    assert [(i["position"], i["sample_id"], i["status"], i["run_id"]) for i in q["items"]] == [
        (0, a["id"], "pending", None), (1, b["id"], "pending", None)]
    assert {k: q["items"][0]["protocol"][k] for k in STEP} == STEP and q["items"][0]["controller"]["kind"] == "2dof"
    assert q["items"][1]["protocol"] == saved["protocol"], "an item by protocol_id stores the template's document"
    assert q["items"][1]["controller"]["kind"] == "auto", "the default controller"
    got = app_client.get(f"/api/queue/{q['id']}").json()
    assert got["items"] == q["items"] and got["name"] == q["name"]
    # The queue holds the rig but cannot start while the run by hand goes on.
    assert _wait_queue(app_client, q["id"], "running")["items"][0]["status"] == "pending"
    assert [x["id"] for x in app_client.get("/api/queue", params={"status": "running"}).json()] == [q["id"]]
    assert app_client.get("/api/queue", params={"status": "completed"}).json() == []


def test_pause_resume_and_cancel_are_409_where_the_state_does_not_allow_them(app_client: Any,
                                                                           rig_busy: dict[str, Any]) -> None:
    c = app_client
    sid = sample(c, "queued", length_um=50.0)["id"]
    first = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": STEP}]}).json()
    _wait_queue(c, first["id"], "running")
    second = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": STEP}]}).json()
    assert second["status"] == "pending", "one queue runs at a time"

    assert c.post(f"/api/queue/{first['id']}/pause").json()["status"] == "paused"
    r = c.post(f"/api/queue/{first['id']}/pause")
    assert r.status_code == 409 and "paused" in r.json()["detail"], r.text
    # Paused, it lets the next queue go; while that one runs the paused one cannot be resumed.
    _wait_queue(c, second["id"], "running")
    r = c.post(f"/api/queue/{first['id']}/resume")
    assert r.status_code == 409 and f"queue {second['id']} is running" in r.json()["detail"], r.text
    assert c.get(f"/api/queue/{first['id']}").json()["status"] == "paused"
    r = c.post(f"/api/queue/{second['id']}/resume")
    assert r.status_code == 409 and "not paused" in r.json()["detail"], r.text

    for q in (second, first):
        done = c.post(f"/api/queue/{q['id']}/cancel").json()
        assert done["status"] == "cancelled" and [i["status"] for i in done["items"]] == ["cancelled"]
    for action in ("pause", "resume", "cancel"):
        r = c.post(f"/api/queue/{first['id']}/{action}")
        assert r.status_code == 409 and "cancelled" in r.json()["detail"], (action, r.text)
    after = c.get(f"/api/queue/{first['id']}").json()
    assert after["status"] == "cancelled" and after["items"][0]["run_id"] is None
    assert [r["id"] for r in c.get("/api/runs").json()] == [rig_busy["id"]], "no queue item ever started"


@pytest.mark.parametrize("action", ["pause", "resume", "cancel"])
def test_an_unknown_queue_is_404_naming_it(app_client: Any, action: str) -> None:
    r = app_client.post(f"/api/queue/4242/{action}")
    assert r.status_code == 404 and "queue 4242" in r.json()["detail"], r.text
    assert app_client.get("/api/queue/4242").status_code == 404


def test_bad_queue_items_are_rejected_before_anything_starts(app_client: Any) -> None:
    c = app_client
    sid = sample(c, "Q1", length_um=50)["id"]
    no_len = sample(c, "nolen")["id"]
    r = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": STEP},
                                              {"sample_id": sid, "protocol": {**STEP, "step_uN": 900}}]})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][:3] == ["body", "items", 1]
    r = c.post("/api/queue", json={"items": [{"sample_id": no_len, "protocol": STEP}]})
    assert r.status_code == 422 and "length" in str(r.json())
    assert c.post("/api/queue", json={"items": [{"sample_id": 999, "protocol": STEP}]}).status_code == 404
    unstable_mec = {"kind": "2dof-mec", "nominal": {"kc_n_per_m": 1000.0}}  # its estimator's poles leave the unit circle
    r = c.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": STEP},
                                              {"sample_id": sid, "protocol": STEP, "controller": unstable_mec}]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "items", 1, "controller", "nominal"], r.text
    assert c.get("/api/queue").json() == []
    assert c.get("/api/runs").json() == []


def test_an_unknown_protocol_id_in_an_item_is_404_naming_the_item(app_client: Any) -> None:
    sid = sample(app_client, "Q2", length_um=50)["id"]
    r = app_client.post("/api/queue", json={"items": [{"sample_id": sid, "protocol": STEP},
                                                       {"sample_id": sid, "protocol_id": 777}]})
    assert r.status_code == 404 and "777" in r.json()["detail"], r.text
    assert stored(app_client)["queues"] == 0


@pytest.mark.parametrize("body, loc", [
    ({"items": []}, ["body", "items"]),
    ({}, ["body", "items"]),
    ({"items": [{"sample_id": 1, "protocol": STEP}] * 1001}, ["body", "items"]),
    ({"items": [{"sample_id": 1, "protocol": STEP}], "rest_s": -1}, ["body", "rest_s"]),
    ({"items": [{"sample_id": 1, "protocol": STEP}], "rest_s": 86401}, ["body", "rest_s"]),
    ({"items": [{"sample_id": 1, "protocol": STEP}], "stop_on_failure": "sometimes"}, ["body", "stop_on_failure"]),
    ({"items": [{"sample_id": 1, "protocol": STEP}], "name": " "}, ["body", "name"]),
    ({"items": [{"sample_id": 1, "protocol": STEP}], "priority": 1}, ["body", "priority"]),
    ({"items": [{"sample_id": 0, "protocol": STEP}]}, ["body", "items", 0, "sample_id"]),
    ({"items": [{"sample_id": 1, "protocol": STEP, "repeat": 2}]}, ["body", "items", 0, "repeat"]),
    ({"items": [{"sample_id": 1, "protocol": {**STEP, "duration_s": "x"}}]}, ["body", "items", 0, "protocol", "step", "duration_s"]),
])
def test_a_bad_queue_is_422_naming_the_field_and_stores_nothing(app_client: Any, body: dict[str, Any],
                                                               loc: list[Any]) -> None:
    sample(app_client, "Q3", length_um=50)
    r = app_client.post("/api/queue", json=body)
    assert r.status_code == 422 and loc in locs(r), r.text
    assert stored(app_client)["queues"] == stored(app_client)["queue_items"] == 0


@pytest.mark.parametrize("params, name", [({"status": "done"}, "status"), ({"limit": 0}, "limit"),
                                          ({"limit": 1001}, "limit"), ({"limit": "all"}, "limit")])
def test_a_bad_queue_filter_is_422_naming_the_query_parameter(app_client: Any, params: dict[str, Any], name: str) -> None:
    r = app_client.get("/api/queue", params=params)
    assert r.status_code == 422 and locs(r) == [["query", name]], r.text
