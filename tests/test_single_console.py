"""One console per data directory, and a taken port stops a console before it changes anything.

Two real `fibril serve` processes: the second, on the first's data directory (another port), must exit at
once naming the first's PID, while the first's run goes on untouched (a second console would otherwise
migrate, mark the first's running run interrupted and open the rig again). A console whose port is taken
must stop before it creates its database.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from conftest import ROOT, ServerProcess, free_port, start_server, wait_status

STEP = {"kind": "step", "preload_uN": 0.1, "step_uN": 0.3, "step_at_s": 1.0, "duration_s": 60.0}
"""Longer than a second console's whole attempt on a loaded test machine: the run is still going when it gives up."""


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = start_server(tmp_path_factory.mktemp("single") / "data")
    try:
        yield s
    finally:
        s.stop()


def _second(env: dict[str, str], timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    """Run another `fibril serve`; one still running after `timeout` (it started after all) is stopped and failed."""
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve"], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"the second console kept running:\n{err[-2000:]}")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_a_second_console_on_the_same_data_dir_exits_naming_the_first(srv: ServerProcess) -> None:
    with srv.client() as c:
        sid = c.post("/api/samples", json={"label": "single-1", "length_um": 50.0, "diameter_nm": 200.0}).json()["id"]
        r = c.post("/api/runs", json={"sample_id": sid, "protocol": STEP})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        wait_status(c, run_id, {"running"})

        t0 = time.monotonic()
        done = _second({**srv.env, "FIBRIL_PORT": str(free_port())})
        assert done.returncode != 0, done
        assert f"PID {srv.proc.pid}" in done.stderr and "data directory" in done.stderr, done.stderr
        assert "Traceback" not in done.stderr
        assert time.monotonic() - t0 < 20

        assert srv.proc.poll() is None
        lock = srv.data_dir / "console.lock"
        assert lock.read_text().strip() == str(srv.proc.pid), "the lock file still names the first console"
        state = c.get("/api/rig").json()
        assert state["rig"]["state"] == "running" and state["run"]["id"] == run_id, state
        assert c.get("/api/health").json()["status"] == "ok"
        assert c.post(f"/api/runs/{run_id}/abort").status_code == 200
        run = wait_status(c, run_id, {"completed", "aborted", "failed", "interrupted"})
        assert run["status"] == "aborted" and run["failure_reason"] != "the console stopped during the run", run
        seq = c.get(f"/api/runs/{run_id}/data", params={"format": "json"}).json()["data"]["seq"]
        assert seq == list(range(run["stored_ticks"])) and len(seq) > 1000  # every tick, none lost to the second


def test_a_taken_port_stops_a_console_before_it_creates_anything(srv: ServerProcess, tmp_path: Path) -> None:
    data = tmp_path / "other"
    done = _second({**srv.env, "FIBRIL_DATA_DIR": str(data), "FIBRIL_PORT": str(srv.port)})
    assert done.returncode != 0, done
    assert f"127.0.0.1:{srv.port}" in done.stderr and "FIBRIL_PORT" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr
    assert not (data / "fibril.sqlite").exists(), "no database was created or migrated"
    with srv.client() as c:
        assert c.get("/api/health").json()["status"] == "ok"


def test_the_lock_is_free_again_once_the_console_has_gone(tmp_path: Path) -> None:
    first = start_server(tmp_path / "data")
    first.stop()
    again = start_server(tmp_path / "data")
    try:
        assert (tmp_path / "data" / "console.lock").read_text().strip() == str(again.proc.pid)
    finally:
        again.stop()
