"""Two consoles, rigs `a` and `b`, each with its own data directory, on one PostgreSQL database (a lab's rigs
sharing one sample database): runs at the same time, every tick stored, each run tagged with its rig, results
across both, a queue on one never touching the other's rig, one console per rig name."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from conftest import POSTGRES_URL, ROOT, ServerProcess, free_port, fresh_database, start_server, wait_status

pytestmark = [pytest.mark.postgres, pytest.mark.skipif(not POSTGRES_URL, reason="FIBRIL_TEST_POSTGRES_URL is not set")]

STEP = {"kind": "step", "preload_uN": 0.1, "step_uN": 0.3, "step_at_s": 0.3, "duration_s": 2.5}


@pytest.fixture
def shared_db(tmp_path: Path) -> Iterator[str]:
    with fresh_database("postgresql", tmp_path / "unused") as url:
        yield url


def _console(tmp_path: Path, url: str, rig: str) -> ServerProcess:
    return start_server(tmp_path / f"data-{rig}", {"FIBRIL_DATABASE_URL": url, "FIBRIL_RIG_NAME": rig})


def _sample(c: httpx.Client, label: str) -> int:
    r = c.post("/api/samples", json={"label": label, "length_um": 50.0, "diameter_nm": 200.0})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _all_ticks(c: httpx.Client, run: dict[str, Any]) -> None:
    seq = np.asarray(c.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()["data"]["seq"])
    assert seq.size == run["stored_ticks"] == run["expected_ticks"]
    np.testing.assert_array_equal(seq, np.arange(seq.size))


def test_two_rigs_on_one_postgresql_database(tmp_path: Path, shared_db: str) -> None:
    a = _console(tmp_path, shared_db, "a")
    b = _console(tmp_path, shared_db, "b")
    try:
        with a.client() as ca, b.client() as cb:
            sa, sb = _sample(ca, "fibril on a"), _sample(cb, "fibril on b")
            ra = ca.post("/api/runs", json={"sample_id": sa, "protocol": STEP}).json()
            rb = cb.post("/api/runs", json={"sample_id": sb, "protocol": STEP}).json()
            assert ra["id"] != rb["id"]
            assert ra["rig_name"] == "a" and rb["rig_name"] == "b"
            wait_status(ca, ra["id"], {"running"})
            wait_status(cb, rb["id"], {"running"})
            done_a = wait_status(ca, ra["id"], {"completed", "failed", "aborted"})
            done_b = wait_status(cb, rb["id"], {"completed", "failed", "aborted"})
            assert done_a["status"] == done_b["status"] == "completed"
            _all_ticks(ca, done_a)
            _all_ticks(cb, done_b)
            _all_ticks(ca, cb.get(f"/api/runs/{rb['id']}").json())  # each console reads the other's runs too

            # Results across both rigs from either console, each run with its rig.
            for c in (ca, cb):
                rows = c.get("/api/results", params={"kind": "step"}).json()["rows"]
                assert {(r["run_id"], r["rig_name"]) for r in rows} >= {(ra["id"], "a"), (rb["id"], "b")}
            only_b = ca.get("/api/results", params={"kind": "step", "rig_name": "b"}).json()["rows"]
            assert {r["run_id"] for r in only_b} == {rb["id"]}

            # A queue on a runs on a only; b's console can see it but not steer it, and b's rig stays idle.
            q = ca.post("/api/queue", json={"name": "a's queue", "rest_s": 0.0, "items": [
                {"sample_id": sa, "protocol": {**STEP, "duration_s": 1.5}}] * 2})
            assert q.status_code == 201, q.text
            qid = q.json()["id"]
            assert q.json()["rig_name"] == "a"
            r = cb.post(f"/api/queue/{qid}/pause")
            assert r.status_code == 409 and "belongs to rig 'a'" in r.json()["detail"], r.text
            deadline = time.monotonic() + 60
            while ca.get(f"/api/queue/{qid}").json()["status"] not in ("completed", "failed", "cancelled"):
                assert cb.get("/api/rig").json()["rig"]["state"] == "idle", "b's rig was touched by a's queue"
                assert time.monotonic() < deadline
                time.sleep(0.1)
            queue = ca.get(f"/api/queue/{qid}").json()
            assert queue["status"] == "completed"
            for item in queue["items"]:
                assert ca.get(f"/api/runs/{item['run_id']}").json()["rig_name"] == "a"

            # Restarting b while a runs leaves a's run alone (each console recovers only its own rig's runs).
            deadline = time.monotonic() + 30
            while ca.get("/api/rig").json()["rig"]["state"] != "idle":  # the queue's return to the start position
                assert time.monotonic() < deadline
                time.sleep(0.1)
            r = ca.post("/api/runs", json={"sample_id": sa, "protocol": {**STEP, "duration_s": 6.0}})
            assert r.status_code == 201, r.text
            long_a = r.json()
            wait_status(ca, long_a["id"], {"running"})
            b.stop()
            b = _console(tmp_path, shared_db, "b")
            assert wait_status(ca, long_a["id"], {"completed", "failed", "aborted", "interrupted"},
                               timeout=30)["status"] == "completed"
    finally:
        a.stop()
        b.stop()


def test_a_second_console_for_the_same_rig_name_is_refused(tmp_path: Path, shared_db: str) -> None:
    a = _console(tmp_path, shared_db, "a")
    try:
        env = {**os.environ, "FIBRIL_DATABASE_URL": shared_db, "FIBRIL_RIG_NAME": "a",
               "FIBRIL_DATA_DIR": str(tmp_path / "data-a2"), "FIBRIL_PORT": str(free_port()),
               "FIBRIL_VISER_ENABLED": "false"}
        done = subprocess.run([sys.executable, "-m", "app.cli", "serve"], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 1
        assert "another console on this database runs rig 'a'" in done.stderr and "FIBRIL_RIG_NAME" in done.stderr
        with a.client() as c:
            assert c.get("/api/health").json()["status"] == "ok"
    finally:
        a.stop()
