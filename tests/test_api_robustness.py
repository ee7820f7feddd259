"""On a real server socket: bodies over the limit get 413 while they stream in; a websocket client that never reads
disturbs neither the loop nor other clients.

Runs on SQLite, and on PostgreSQL too when FIBRIL_TEST_POSTGRES_URL is set. The router rules on bad input
(4xx naming the field, nothing stored) are tested in process: tests/test_api_bad_input.py, test_api_runs.py,
test_api_samples.py.
"""

from __future__ import annotations

import asyncio
import base64
import os
import socket
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import orjson
import pytest
from websockets.asyncio.client import connect

from conftest import BACKENDS, ServerProcess, fresh_database, start_server, wait_status

MiB = 1 << 20


@pytest.fixture(scope="module", params=BACKENDS)
def srv(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """One console per database backend for this module."""
    data = tmp_path_factory.mktemp("robust") / "data"
    with fresh_database(getattr(request, "param", "sqlite"), data) as url:
        s = start_server(data, {"FIBRIL_DATABASE_URL": url, "FIBRIL_VISER_ENABLED": "false"})
        try:
            yield s
        finally:
            s.stop()


@pytest.fixture(scope="module")
def sample(srv: ServerProcess) -> dict[str, Any]:
    with srv.client() as c:
        r = c.post("/api/samples", json={"label": "robust-base", "length_um": 50.0, "diameter_nm": 200.0})
        assert r.status_code == 201, r.text
        return r.json()  # type: ignore[no-any-return]


def _step(**kw: object) -> dict[str, object]:
    return {"kind": "step", "preload_uN": 0.1, "step_uN": 0.3, "step_at_s": 0.2, "duration_s": 0.5, **kw}


def _counts(c: httpx.Client) -> tuple[int, int, int]:
    return (len(c.get("/api/samples").json()), len(c.get("/api/protocols").json()), len(c.get("/api/runs").json()))


def test_huge_bodies_get_413_before_they_are_stored(srv: ServerProcess) -> None:
    with srv.client() as c:
        before = _counts(c)
        big = orjson.dumps({"label": "big", "notes": "x" * (2 * MiB)})
        r = c.post("/api/samples", content=big, headers={"content-type": "application/json"})
        assert r.status_code == 413 and "at most 1048576 bytes" in r.json()["detail"]

        def chunks() -> Iterator[bytes]:  # no Content-Length: the limit applies while the body streams in
            yield b'{"label": "chunked", "notes": "'
            for _ in range(40):
                yield b"y" * 65536
            yield b'"}'

        r = c.post("/api/samples", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413, r.text
        assert _counts(c) == before
        ok = c.post("/api/samples", json={"label": "just-under", "notes": "z" * 19_000})
        assert ok.status_code == 201


def _ws_handshake_and_never_read(port: int) -> socket.socket:
    """A websocket client that completes the handshake and then never reads a byte."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET /ws/live HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert b" 101 " in head.split(b"\r\n", 1)[0], head
    return sock


async def _watch_run(srv: ServerProcess, body: dict[str, Any]) -> tuple[dict[str, Any], list[dict[str, Any]], list[dict[str, Any]]]:
    async with connect(srv.ws_url, max_size=None, open_timeout=10) as ws:
        await ws.recv()
        async with httpx.AsyncClient(base_url=srv.url, timeout=10) as c:
            r = await c.post("/api/runs", json=body)
        assert r.status_code == 201, r.text
        run = r.json()
        ticks: list[dict[str, Any]] = []
        gaps: list[dict[str, Any]] = []
        deadline = time.monotonic() + 30
        while True:
            msg = orjson.loads(await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic())))
            if msg["type"] == "ticks" and msg["run_id"] == run["id"]:
                ticks.append(msg)
            elif msg["type"] == "gap":
                gaps.append(msg)
            elif msg["type"] == "run" and msg.get("run_id") == run["id"] and msg["event"] != "started":
                return run, ticks, gaps


def test_a_websocket_client_that_never_reads_disturbs_neither_the_loop_nor_others(srv: ServerProcess, sample: dict[str, Any]) -> None:
    stalled = [_ws_handshake_and_never_read(srv.port) for _ in range(3)]
    try:
        duration_s = 3.0
        body = {"sample_id": sample["id"], "protocol": _step(duration_s=duration_s, step_at_s=1.0)}
        run, ticks, gaps = asyncio.run(_watch_run(srv, body))
        with srv.client() as c:
            assert c.get("/api/health").json()["loop_alive"] is True
            done = wait_status(c, run["id"], {"completed", "aborted", "failed", "interrupted"})
        n = round(duration_s / run["period_s"]) + done["rig"]["approach"]["ticks"]  # the gentle start first
        assert done["status"] == "completed", done
        assert done["expected_ticks"] == done["stored_ticks"] == done["timing"]["ticks"] == n
        assert not gaps, "the reading client was never skipped"
        seqs = np.concatenate([np.arange(f["seq0"], f["seq0"] + f["n"]) for f in ticks])
        np.testing.assert_array_equal(seqs, np.arange(n))
    finally:
        for s in stalled:
            s.close()
