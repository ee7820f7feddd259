"""SIGKILL and SIGTERM during a run of a real server process: what survives a restart."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import websockets

from tests.conftest import ServerProcess, start_server, wait_status


async def _follow(ws_url: str, run_id: int, seconds: float) -> int:
    """Highest tick seq of `run_id` seen live within `seconds`."""
    last = -1
    async with websockets.connect(ws_url, max_size=None) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = json.loads(await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic())))
            except TimeoutError:
                break
            if msg["type"] == "ticks" and msg["run_id"] == run_id:
                last = msg["seq0"] + msg["n"] - 1
    return last


def _start_long_run(srv: ServerProcess) -> int:
    with srv.client() as c:
        sample = c.post("/api/samples", json={"label": "crash", "length_um": 40}).json()
        r = c.post("/api/runs", json={"sample_id": sample["id"], "protocol": {
            "kind": "creep", "preload_uN": 0.1, "preload_s": 0.5, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 60}})
        assert r.status_code == 201, r.text
        run_id = int(r.json()["id"])
        wait_status(c, run_id, {"running"})
        return run_id


def _stored_seq(srv: ServerProcess, run_id: int) -> np.ndarray:
    with srv.client() as c:
        doc = c.get(f"/api/runs/{run_id}/data", params={"format": "json"}).json()
    return np.asarray(doc["data"]["seq"])


def test_sigkill_loses_at_most_200_ms_and_the_run_becomes_interrupted(tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = start_server(data)
    run_id = _start_long_run(srv)
    seen = asyncio.run(_follow(srv.ws_url, run_id, 2.0))
    srv.proc.send_signal(signal.SIGKILL)
    srv.proc.wait(10)
    assert seen > 1000

    srv2 = start_server(data, port=srv.port)
    try:
        with srv2.client() as c:
            run = c.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "interrupted"
        assert "stopped during the run" in run["failure_reason"]
        seq = _stored_seq(srv2, run_id)
        np.testing.assert_array_equal(seq, np.arange(seq.size))
        assert seq.size == run["stored_ticks"]
        # The loop produced at least `seen` + 1 ticks before the kill; at most 200 may be missing.
        assert seq.size >= seen + 1 - 200
    finally:
        srv2.stop()


@pytest.mark.parametrize("to_group", [False, True], ids=["console", "process-group"])
def test_sigterm_ends_the_run_aborted_with_every_tick_flushed(tmp_path: Path, to_group: bool) -> None:
    """SIGTERM to the console alone, or to its whole process group (what systemd and `kill -- -PGID` do, so the
    loop's own process gets it too): the run ends aborted with every tick, not failed."""
    data = tmp_path / "data"
    srv = start_server(data, new_session=to_group)
    run_id = _start_long_run(srv)
    seen = asyncio.run(_follow(srv.ws_url, run_id, 1.5))
    if to_group:
        os.killpg(srv.proc.pid, signal.SIGTERM)
        code = srv.proc.wait(20)
    else:
        code = srv.stop(signal.SIGTERM)
    # uvicorn re-raises the signal once its shutdown (and so the console's) has completed.
    assert code in (0, -signal.SIGTERM), srv.log()
    assert "Application shutdown complete" in srv.log()

    srv2 = start_server(data, port=srv.port)
    try:
        with srv2.client() as c:
            run = c.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "aborted"
        assert run["failure_reason"] == "the console was shut down"
        seq = _stored_seq(srv2, run_id)
        np.testing.assert_array_equal(seq, np.arange(seq.size))
        assert seq.size > seen
        assert run["results"]["max_force_n"] > 0.5e-6  # the figures of the record it kept
    finally:
        srv2.stop()
