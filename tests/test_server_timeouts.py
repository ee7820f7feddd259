"""Server timeouts on a real socket: idle connections and requests that never arrive in full are closed.

A client that opens a connection and sends nothing, sends half a request's headers and stops, or dribbles
header bytes to keep the connection alive (slowloris) must lose the connection within a bound; whole
requests, and websockets, are untouched. The console runs here with short timeouts so the test is quick.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import httpx
import orjson
import pytest
from websockets.sync.client import connect

from conftest import ServerProcess, start_server

REQUEST_S = 1.0
KEEP_ALIVE_S = 1
MAX_HEADER_BYTES = 8192
SLACK_S = 2.0
"""How much later than its timeout a connection may close (a loaded test machine)."""


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = start_server(tmp_path_factory.mktemp("timeouts") / "data",
                     {"FIBRIL_HTTP_REQUEST_TIMEOUT_S": str(REQUEST_S), "FIBRIL_HTTP_KEEP_ALIVE_S": str(KEEP_ALIVE_S),
                      "FIBRIL_HTTP_MAX_HEADER_BYTES": str(MAX_HEADER_BYTES)})
    try:
        yield s
    finally:
        s.stop()


def _closed_after(sock: socket.socket, limit_s: float, dribble: bytes = b"") -> tuple[float, bytes]:
    """Seconds until the server closes `sock` (reading what it sends; sending `dribble` a byte every 0.2 s)."""
    t0 = time.monotonic()
    got = b""
    sock.settimeout(0.2)
    i = 0
    while time.monotonic() - t0 < limit_s:
        try:
            chunk = sock.recv(65536)
        except socket.timeout:
            if i < len(dribble):
                try:
                    sock.sendall(dribble[i:i + 1])
                except OSError:  # closed meanwhile (a reset): that is a close too
                    return time.monotonic() - t0, got
                i += 1
            continue
        except ConnectionResetError:
            return time.monotonic() - t0, got
        if not chunk:
            return time.monotonic() - t0, got
        got += chunk
    raise AssertionError(f"the connection was still open after {limit_s} s (received {got[:200]!r})")


def _open(srv: ServerProcess) -> socket.socket:
    return socket.create_connection(("127.0.0.1", srv.port), timeout=5)


def test_partial_headers_are_closed_within_the_request_timeout(srv: ServerProcess) -> None:
    with _open(srv) as sock:
        sock.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nX-Slow: ".encode())
        elapsed, got = _closed_after(sock, REQUEST_S + SLACK_S)
    assert elapsed >= REQUEST_S * 0.8, elapsed
    assert got == b"" or got.startswith(b"HTTP/1.1 408"), got


def test_a_slowloris_dribble_does_not_keep_the_connection(srv: ServerProcess) -> None:
    with _open(srv) as sock:
        sock.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n".encode())
        _closed_after(sock, REQUEST_S + SLACK_S, dribble=b"X-A: " + b"a" * 200)


def test_a_body_that_never_ends_is_closed_and_stores_nothing(srv: ServerProcess) -> None:
    with _open(srv) as sock:
        sock.sendall(f"POST /api/samples HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nContent-Type: application/json\r\n"
                     f"Content-Length: 200\r\n\r\n{{\"label\": \"slow-body\", \"notes\": \"".encode())
        _, got = _closed_after(sock, REQUEST_S + SLACK_S, dribble=b"n" * 200)
    assert b"201" not in got
    with httpx.Client(base_url=srv.url, timeout=10) as c:
        assert c.get("/api/samples", params={"label": "slow-body"}).json() == []


def test_a_connection_that_sends_nothing_is_closed(srv: ServerProcess) -> None:
    with _open(srv) as sock:
        _closed_after(sock, REQUEST_S + SLACK_S)


def test_an_idle_keep_alive_connection_is_closed(srv: ServerProcess) -> None:
    with _open(srv) as sock:
        sock.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n\r\n".encode())
        elapsed, got = _closed_after(sock, KEEP_ALIVE_S + SLACK_S)
    assert got.startswith(b"HTTP/1.1 200"), got


def test_partial_headers_after_a_response_are_closed_too(srv: ServerProcess) -> None:
    with _open(srv) as sock:
        sock.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n\r\nGET /api/health HTTP/1.1\r\n".encode())
        _, got = _closed_after(sock, REQUEST_S + SLACK_S, dribble=b"X-B: " + b"b" * 200)
    assert got.count(b"HTTP/1.1 200") == 1, got


def test_whole_requests_and_websockets_are_untouched(srv: ServerProcess) -> None:
    with httpx.Client(base_url=srv.url, timeout=10) as c:
        for _ in range(3):
            assert c.get("/api/health").status_code == 200
        with connect(srv.ws_url, open_timeout=10) as ws:
            assert orjson.loads(ws.recv(timeout=10))["type"] == "state"
            time.sleep(REQUEST_S + KEEP_ALIVE_S + 0.5)
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                frame = orjson.loads(ws.recv(timeout=5))
                if frame["type"] == "state":
                    break
            else:
                raise AssertionError("no state frame after the timeouts had passed")
        assert c.get("/api/health").status_code == 200


def test_a_header_block_over_the_limit_is_refused(srv: ServerProcess) -> None:
    with _open(srv) as sock:  # the limit bounds what the server buffers of headers still arriving
        big = "a" * (MAX_HEADER_BYTES + 2000)
        sock.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nX-Big: {big}".encode())
        time.sleep(0.2)
        try:
            sock.sendall(b"\r\n\r\n")
        except OSError:
            pass  # already refused and closed
        _, got = _closed_after(sock, SLACK_S)
    assert got.startswith(b"HTTP/1.1 400"), got[:100]
    with _open(srv) as sock:  # just under the limit is fine
        small = "a" * (MAX_HEADER_BYTES - 500)
        sock.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nX-Big: {small}".encode())
        time.sleep(0.2)
        sock.sendall(b"\r\n\r\n")
        _, got = _closed_after(sock, KEEP_ALIVE_S + SLACK_S)
    assert got.startswith(b"HTTP/1.1 200"), got[:100]
