"""/api/rig and /api/health in process (`app_client`): the state a script reads, e-stop and re-arm, and what
each refuses (409) without changing the rig's state."""

from __future__ import annotations

import pytest

import time
from typing import Any

from api_util import FINISHED, sample, step, stored
from conftest import wait_status


def _wait_rig(c: Any, state: str, timeout: float = 5.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        info = c.get("/api/rig").json()
        if info["rig"]["state"] == state:
            return info  # type: ignore[no-any-return]
        assert time.monotonic() < deadline, f"the rig is {info['rig']['state']}, not {state}"
        time.sleep(0.01)


def test_an_idle_rig_reports_its_limits_period_and_no_run(app_client: Any) -> None:
    info = app_client.get("/api/rig").json()
    rig = info["rig"]
    assert rig["state"] == "idle" and rig["backend"] == app_client.app.state.settings.rig_backend == "sim"
    assert info["run"] is None and info["queue"] is None
    limits = rig["limits"]
    assert limits["x_min_um"] < limits["x_max_um"] and limits["force_max_uN"] > 0
    assert rig["period_s"] == 0.001, "the twin's 1 ms loop"
    # The loop ticks while idle: the tick count moves on.
    deadline = time.monotonic() + 5
    while app_client.get("/api/rig").json()["rig"]["ticks"] <= rig["ticks"]:
        assert time.monotonic() < deadline, "the loop does not tick while idle"
        time.sleep(0.01)
    health = app_client.get("/api/health").json()
    assert health["status"] == "ok" and health["loop_alive"] is True and health["reason"] is None


def test_the_rig_reports_the_active_run_and_its_progress(app_client: Any) -> None:
    s = sample(app_client, "progress", length_um=50.0)
    run = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step(duration_s=20.0)}).json()
    wait_status(app_client, run["id"], {"running"}, timeout=10)
    try:
        info = _wait_rig(app_client, "running")
        progress = info["run"]
        approach = run["rig"]["approach"]["ticks"]  # the gentle start: from rest to the 0.1 µN preload
        assert progress["id"] == run["id"] and progress["expected_ticks"] == run["expected_ticks"] == 20_000 + approach
        assert 0 <= progress["elapsed_s"] < progress["total_s"] == pytest.approx(20.0 + approach * 1e-3)
    finally:
        app_client.post(f"/api/runs/{run['id']}/abort")
    assert _wait_rig(app_client, "idle")["run"] is None


def test_during_a_run_the_rig_reports_its_newest_reading_not_the_one_before_the_run(app_client: Any) -> None:
    """A step from 0.1 to 0.4 µN: while it holds, GET /api/rig reads the held force, not the force at rest."""
    s = sample(app_client, "newest", length_um=50.0)
    at_rest = app_client.get("/api/rig").json()["rig"]["force_uN"]
    run = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step(duration_s=20.0, step_at_s=0.2)}).json()
    try:
        wait_status(app_client, run["id"], {"running"}, timeout=10)
        deadline = time.monotonic() + 10
        while True:
            info = app_client.get("/api/rig").json()
            if info["run"] and info["run"]["elapsed_s"] > 1.0:
                break
            assert time.monotonic() < deadline
            time.sleep(0.02)
        readings = [app_client.get("/api/rig").json()["rig"] for _ in range(3)]
        assert all(abs(r["force_uN"] - 0.4) < 0.05 for r in readings), (at_rest, readings)
        assert abs(at_rest - 0.4) > 0.2
        assert len({r["ticks"] for r in readings}) == 3
    finally:
        app_client.post(f"/api/runs/{run['id']}/abort")


def test_rearm_is_409_unless_the_rig_is_estopped_and_changes_nothing(app_client: Any) -> None:
    r = app_client.post("/api/rig/rearm")
    assert r.status_code == 409 and "idle" in r.json()["detail"], r.text
    assert app_client.get("/api/rig").json()["rig"]["state"] == "idle"


def test_estop_holds_the_rig_until_rearmed_and_refuses_runs_meanwhile(app_client: Any) -> None:
    c = app_client
    s = sample(c, "estop", length_um=50.0)
    r = c.post("/api/rig/estop")
    assert r.status_code == 200 and r.json()["accepted"] is True
    _wait_rig(c, "estopped")
    before = stored(c)
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": step()})
    assert r.status_code == 409 and "re-arm" in r.json()["detail"], r.text
    assert stored(c) == before, "the refused run was not stored"
    # A second e-stop is accepted and changes nothing; re-arm brings the rig back once.
    assert c.post("/api/rig/estop").status_code == 200
    assert c.post("/api/rig/rearm").status_code == 200
    _wait_rig(c, "idle")
    assert c.post("/api/rig/rearm").status_code == 409
    run = c.post("/api/runs", json={"sample_id": s["id"], "protocol": step()})
    assert run.status_code == 201, run.text
    assert wait_status(c, run.json()["id"], FINISHED)["status"] == "completed"


def test_estop_during_a_run_aborts_it_and_keeps_its_ticks(app_client: Any) -> None:
    c = app_client
    s = sample(c, "estopped run", length_um=50.0)
    run = c.post("/api/runs", json={"sample_id": s["id"], "protocol": step(duration_s=20.0)}).json()
    wait_status(c, run["id"], {"running"}, timeout=10)
    time.sleep(0.3)
    assert c.post("/api/rig/estop").status_code == 200
    done = wait_status(c, run["id"], FINISHED)
    assert done["status"] == "aborted" and done["outcome"] == "estop", done
    data = c.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()
    assert 0 < data["n"] == done["stored_ticks"] < done["expected_ticks"]
    assert data["data"]["seq"] == list(range(data["n"])), "every tick up to the e-stop, none missing"
    _wait_rig(c, "estopped")
    assert c.post("/api/rig/rearm").status_code == 200
    _wait_rig(c, "idle")
