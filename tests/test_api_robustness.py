"""Bad input everywhere gets a 4xx that names the problem; a websocket client that never reads disturbs no one.

Runs on SQLite, and on PostgreSQL too when FIBRIL_TEST_POSTGRES_URL is set (PostgreSQL refuses NUL characters
and 64-bit ids that SQLite would take, so both backends must give the same answers).
"""

from __future__ import annotations

import asyncio
import base64
import json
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


# (name, method, path, raw body or None, content type, expected status, text the answer must contain)
CASES: list[tuple[str, str, str, bytes | None, str, int, str]] = [
    ("malformed JSON", "POST", "/api/samples", b'{"label": ', "application/json", 422, "JSON decode error"),
    ("not an object", "POST", "/api/samples", b'[1, 2]', "application/json", 422, "valid dictionary"),
    ("wrong type", "POST", "/api/samples", b'{"label": 123}', "application/json", 422, '"label"'),
    ("unknown field", "POST", "/api/samples", b'{"label": "x", "colour": "red"}', "application/json", 422, "colour"),
    ("NaN length", "POST", "/api/samples", b'{"label": "x", "length_um": NaN}', "application/json", 422, "finite number"),
    ("infinite length", "POST", "/api/samples", b'{"label": "x", "length_um": 1e999}', "application/json", 422, "finite number"),
    ("-Infinity diameter", "POST", "/api/samples", b'{"label": "x", "diameter_nm": -Infinity}', "application/json", 422, "finite number"),
    ("zero length", "POST", "/api/samples", b'{"label": "x", "length_um": 0}', "application/json", 422, "greater than or equal to 1"),
    ("underflowing diameter", "POST", "/api/samples", b'{"label": "x", "diameter_nm": 5e-324}', "application/json", 422, "diameter_nm"),
    ("lone surrogate", "POST", "/api/samples", b'{"label": "\\ud800"}', "application/json", 422, "unicode"),
    ("NUL in label", "POST", "/api/samples", b'{"label": "a\\u0000b"}', "application/json", 422, "control characters"),
    ("escape in notes", "POST", "/api/samples", b'{"label": "x", "notes": "\\u001b[2J"}', "application/json", 422, "U+001B"),
    ("blank label", "POST", "/api/samples", b'{"label": "   "}', "application/json", 422, "blank"),
    ("label too long", "POST", "/api/samples", orjson.dumps({"label": "x" * 201}), "application/json", 422, "200 characters"),
    ("5000-digit number", "POST", "/api/samples", b'{"label": "x", "length_um": ' + b"9" * 5000 + b"}", "application/json", 400, "could not be parsed"),
    ("JSON sent as text/plain", "POST", "/api/samples", b'{"label": "x"}', "text/plain", 422, "valid dictionary"),
    ("id beyond 32 bits", "GET", "/api/samples/2147483648", None, "", 422, "less than or equal to 2147483647"),
    ("id beyond 64 bits", "GET", "/api/runs/99999999999999999999999", None, "", 422, "less than or equal"),
    ("negative id", "DELETE", "/api/protocols/-1", None, "", 422, "greater than or equal to 1"),
    ("id that is not a number", "GET", "/api/runs/abc/data", None, "", 422, "valid integer"),
    ("missing sample", "GET", "/api/samples/2147483647", None, "", 404, "does not exist"),
    ("missing run", "POST", "/api/runs/2147483647/abort", None, "", 404, "does not exist"),
    ("NaN query", "GET", "/api/samples?diameter_min_nm=nan", None, "", 422, "finite number"),
    ("NUL in query", "GET", "/api/samples?label=%00", None, "", 422, "control characters"),
    ("bad export format", "GET", "/api/runs/1/data?format=xlsx", None, "", 422, "'csv' or 'json'"),
    ("negative duration", "POST", "/api/protocols", orjson.dumps({"name": "neg", "protocol": _step(duration_s=-1)}),
     "application/json", 422, "duration_s"),
    ("step after the end", "POST", "/api/protocols", orjson.dumps({"name": "late", "protocol": _step(step_at_s=9)}),
     "application/json", 422, "step_at_s must be before duration_s"),
    ("unknown protocol kind", "POST", "/api/protocols", orjson.dumps({"name": "k", "protocol": {"kind": "twist"}}),
     "application/json", 422, "step"),
]


def _counts(c: httpx.Client) -> tuple[int, int, int]:
    return (len(c.get("/api/samples").json()), len(c.get("/api/protocols").json()), len(c.get("/api/runs").json()))


def test_bad_input_answers_4xx_naming_the_problem(srv: ServerProcess, sample: dict[str, Any]) -> None:
    with srv.client() as c:
        before = _counts(c)
        for name, method, path, body, ctype, status, text in CASES:
            r = c.request(method, path, content=body, headers={"content-type": ctype} if ctype else {})
            assert r.status_code == status, (name, r.status_code, r.text[:300])
            assert r.headers["content-type"] == "application/json", name
            assert text in r.text, (name, r.text[:300])
        assert _counts(c) == before, "nothing was stored"
        assert c.get("/api/health").json()["loop_alive"] is True


def test_bad_runs_name_the_field(srv: ServerProcess, sample: dict[str, Any]) -> None:
    sid = sample["id"]
    cases: list[tuple[dict[str, Any], int, list[object], str]] = [
        ({"sample_id": sid, "protocol": _step(), "controller": {"gains": {"kp_m_per_n": float("nan")}}}, 422,
         ["body", "controller", "gains", "kp_m_per_n"], "finite number"),
        ({"sample_id": sid, "protocol": _step(), "controller": {"nominal": {"kc_n_per_m": float("inf")}}}, 422,
         ["body", "controller", "nominal", "kc_n_per_m"], "finite number"),
        ({"sample_id": sid, "protocol": {"kind": "dma", "mean_uN": 1, "amplitude_uN": 0.2, "frequencies_hz": [2, 100],
                                          "cycles": 4, "preload_s": 0}}, 422,
         ["body", "protocol", "frequencies_hz", 1], "fewer than 20 ticks per cycle"),
        ({"sample_id": sid, "protocol": _step(step_uN=5000)}, 422, ["body", "protocol", "step", "step_uN"], "less than or equal"),
        ({"sample_id": sid, "protocol": _step(preload_uN=-0.1)}, 422, ["body", "protocol", "step", "preload_uN"], "greater than"),
        ({"sample_id": 2**40, "protocol": _step()}, 422, ["body", "sample_id"], "2147483647"),
        ({"sample_id": sid}, 422, ["body", "protocol"], "protocol_id"),
    ]
    with srv.client() as c:
        for body, status, loc, text in cases:
            r = c.post("/api/runs", content=_json_with_nonfinite(body), headers={"content-type": "application/json"})
            assert r.status_code == status, (body, r.text)
            errors = r.json()["detail"]
            assert any(e["loc"] == loc and text in e["msg"] for e in errors), (loc, errors)
        assert c.get("/api/runs").json() == [], "no run was created"


def _json_with_nonfinite(doc: Any) -> bytes:
    """JSON with NaN/Infinity tokens where the document holds non-finite floats (what a careless client sends)."""
    return json.dumps(doc, allow_nan=True).encode()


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


def test_unicode_labels_round_trip_and_are_searchable(srv: ServerProcess) -> None:
    labels = ["Kollagen-Fibrille µ-01", "试样 №2 (小鼠尾腱)", "фибрилла 🧬 3", "e\u0301 composed", "RTL \u05e2\u05d1\u05e8\u05d9\u05ea"]
    with srv.client() as c:
        ids = []
        for label in labels:
            r = c.post("/api/samples", json={"label": label, "species": "mäuse", "length_um": 42.0, "notes": "a\tb\nc"})
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        for sid, label in zip(ids, labels):
            got = c.get(f"/api/samples/{sid}").json()
            assert got["label"] == label and got["notes"] == "a\tb\nc" and got["species"] == "mäuse"
        assert [s["label"] for s in c.get("/api/samples", params={"label": "KOLLAGEN"}).json()] == [labels[0]]
        assert [s["label"] for s in c.get("/api/samples", params={"label": "小鼠"}).json()] == [labels[1]]
        assert c.post("/api/samples", json={"label": labels[2]}).status_code == 409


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
        n = round(duration_s / run["period_s"])
        assert done["status"] == "completed", done
        assert done["expected_ticks"] == done["stored_ticks"] == done["timing"]["ticks"] == n
        assert not gaps, "the reading client was never skipped"
        seqs = np.concatenate([np.arange(f["seq0"], f["seq0"] + f["n"]) for f in ticks])
        np.testing.assert_array_equal(seqs, np.arange(n))
    finally:
        for s in stalled:
            s.close()
