"""The control loop in a process of its own (the console's default), over a real server.

What an operator relies on when the loop lives in another process: an e-stop still reaches the
piezo within two ticks; if the loop's process dies the rig is reported in FAULT and the run fails
with every tick recorded until then; and the loop's process never outlives the console (no
orphan left commanding a piezo).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import httpx
import numpy as np

from tests.conftest import ServerProcess, start_server, wait_status


def _children(pid: int) -> list[int]:
    """Processes whose parent is `pid` (from /proc)."""
    kids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if int(stat[stat.rindex(")") + 2:].split()[1]) == pid:
            kids.append(int(entry.name))
    return kids


def _loop_pid(srv: ServerProcess) -> int:
    """PID of the console's loop process (its child running app.loop.process)."""
    for pid in _children(srv.proc.pid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"app.loop.process" in cmd:
            return pid
    raise AssertionError(f"no loop process among the children of {srv.proc.pid}")


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _creep(c: httpx.Client, hold_s: float = 30.0) -> int:
    sample = c.post("/api/samples", json={"label": f"loop process {time.monotonic_ns()}", "length_um": 40}).json()
    r = c.post("/api/runs", json={"sample_id": sample["id"], "protocol": {
        "kind": "creep", "preload_uN": 0.1, "preload_s": 0.3, "hold_uN": 0.6, "ramp_s": 0.05, "hold_s": hold_s}})
    assert r.status_code == 201, r.text
    run_id = int(r.json()["id"])
    wait_status(c, run_id, {"running"})
    return run_id


def _wait_ticks(c: httpx.Client, n: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run = c.get("/api/rig").json().get("run")
        if run and run["elapsed_ticks"] >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"the run did not reach {n} ticks")


def test_the_loop_runs_in_its_own_real_time_process(server: ServerProcess) -> None:
    pid = _loop_pid(server)
    with server.client() as c:
        rig = c.get("/api/rig").json()["rig"]
        t0 = rig["ticks"]
        time.sleep(0.3)
        ticks = c.get("/api/rig").json()["rig"]["ticks"]
    assert rig["state"] == "idle"
    assert 150 <= ticks - t0 <= 600, "the loop's tick counter, read from shared memory, advances at about 1 kHz"
    policies = {os.sched_getscheduler(int(t.name)) for t in Path(f"/proc/{pid}/task").iterdir()}
    if rig["realtime_priority"]:
        assert os.SCHED_FIFO in policies, "the loop thread of the child runs at SCHED_FIFO"
    cpus = os.sched_getaffinity(0)
    if len(cpus) >= 2:  # FIBRIL_LOOP_CPU=auto: the loop on the last CPU, the console's threads on the others
        assert os.sched_getaffinity(pid) == {max(cpus)}
        console_cpus = {c for t in Path(f"/proc/{server.proc.pid}/task").iterdir() for c in os.sched_getaffinity(int(t.name))}
        assert console_cpus == cpus - {max(cpus)}


def test_the_loops_deadlines_are_on_the_hosts_monotonic_clock(server: ServerProcess) -> None:
    """/api/rig's epoch and a run's first deadline place the loop's ticks on this machine's CLOCK_MONOTONIC."""
    with server.client() as c:
        before = time.monotonic_ns()
        rig = c.get("/api/rig").json()["rig"]
        after = time.monotonic_ns()
        epoch, k, period_ns = rig["loop_epoch_monotonic_ns"], rig["ticks"], round(rig["period_s"] * 1e9)
        assert epoch + (k - 1) * period_ns <= after, "tick k−1 has run, so it was due before the answer came"
        assert epoch + k * period_ns >= before - 50_000_000, "tick k had not run yet: due after the request (or just)"
        posted = time.monotonic_ns()
        run_id = _creep(c, hold_s=0.5)
        run = wait_status(c, run_id, {"completed"})
    first = next(e["data"] for e in run["events"] if e["kind"] == "started")["first_deadline_monotonic_ns"]  # type: ignore[index]
    assert (first - epoch) % period_ns == 0, "the run's first tick is one of the loop's ticks"
    assert posted < first + period_ns, "the run's first tick came after it was asked for"
    assert first - posted < 2_000_000_000


def test_estop_reaches_the_loop_process_within_two_ticks(server: ServerProcess) -> None:
    with server.client() as c:
        run_id = _creep(c)
        _wait_ticks(c, 300)
        assert c.post("/api/rig/estop").status_code == 200
        run = wait_status(c, run_id, {"aborted"})
        assert run["outcome"] == "estop"
        latency = next(e["data"] for e in run["events"] if e["kind"] == "estop")  # type: ignore[index, union-attr]
        assert 1.0 <= latency["latency_ticks"] <= 2.0, "taken at the first tick after it reached the loop's queue"
        assert latency["latency_ms"] > 0
        assert c.get("/api/rig").json()["rig"]["state"] == "estopped"
        assert c.post("/api/rig/rearm").status_code == 200
        deadline = time.monotonic() + 5
        while c.get("/api/rig").json()["rig"]["state"] != "idle" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert c.get("/api/rig").json()["rig"]["state"] == "idle"


def test_a_dead_loop_process_faults_the_rig_and_fails_the_run_with_its_ticks(server: ServerProcess) -> None:
    with server.client() as c:
        run_id = _creep(c)
        _wait_ticks(c, 500)
        os.kill(_loop_pid(server), signal.SIGKILL)
        run = wait_status(c, run_id, {"failed"}, timeout=10)
        assert "loop's process ended unexpectedly" in str(run["failure_reason"])
        assert run["outcome"] == "fault"
        rig = c.get("/api/rig").json()["rig"]
        assert rig["state"] == "fault"
        assert c.get("/api/health").json()["loop_alive"] is False
        data = c.get(f"/api/runs/{run_id}/data", params={"format": "json"}).json()["data"]
        seq = np.asarray(data["seq"])
        assert seq.size == run["stored_ticks"] and seq.size >= 500
        assert np.array_equal(seq, np.arange(seq.size)), "every tick up to the death is stored, in order"
        # A dead loop takes no new run.
        sample = c.get("/api/samples").json()[0]
        r = c.post("/api/runs", json={"sample_id": sample["id"], "protocol": {
            "kind": "step", "preload_uN": 0.0, "step_uN": 0.2, "step_at_s": 0.2, "duration_s": 0.5}})
        assert r.status_code == 409 and "restart the console" in r.json()["detail"], r.text
        # Re-arm cannot bring a dead loop back, and says what does; health says the loop is gone.
        r = c.post("/api/rig/rearm")
        assert r.status_code == 409 and "restart the console" in r.json()["detail"], r.text
        health = c.get("/api/health").json()
        assert health["status"] == "fault" and health["loop_alive"] is False
        assert "loop's process ended unexpectedly" in health["reason"]


def test_the_loop_process_ends_with_the_console(tmp_path: Path) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        srv = start_server(tmp_path / f"data-{sig}")
        try:
            pid = _loop_pid(srv)
            with srv.client() as c:
                _creep(c)
            srv.stop(sig)
            deadline = time.monotonic() + 5
            while _alive(pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert not _alive(pid), f"the loop process outlived a console ended by {signal.Signals(sig).name}"
        finally:
            srv.stop()
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
