"""Access: refused public binds, the API token on writes and websockets, open reads on loopback, origins, static files."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import orjson
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from conftest import ROOT, ServerProcess, free_port, start_server

TOKEN = "s3cret-token-for-tests"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FIBRIL_") and k != "DATABASE_URL"}
    return {**env, **extra}


def _serve(tmp_path: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app.cli", "serve", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, env=_env(FIBRIL_DATA_DIR=str(tmp_path / "d"), FIBRIL_PORT=str(free_port()), **env))


def test_public_bind_without_token_refuses_to_start(tmp_path: Path) -> None:
    for args, env in ((("--host", "0.0.0.0"), {}), ((), {"FIBRIL_HOST": "192.0.2.7"})):
        done = _serve(tmp_path, *args, **env)
        assert done.returncode == 1, done
        assert "refusing to bind" in done.stderr and "FIBRIL_API_TOKEN" in done.stderr, done.stderr
        assert "Traceback" not in done.stderr
    assert not (tmp_path / "d").exists(), "nothing is created before the settings are accepted"


def test_public_3d_view_refuses_to_start_token_or_not(tmp_path: Path) -> None:
    for env in ({}, {"FIBRIL_API_TOKEN": TOKEN}):
        done = _serve(tmp_path, FIBRIL_VISER_HOST="0.0.0.0", **env)
        assert done.returncode == 1
        assert "3D view on 0.0.0.0" in done.stderr and "checks neither FIBRIL_API_TOKEN" in done.stderr, done.stderr


def test_short_token_or_wildcard_origin_refuses_to_start(tmp_path: Path) -> None:
    short = _serve(tmp_path, FIBRIL_API_TOKEN="abc")
    assert short.returncode == 1 and "at least 8 characters" in short.stderr, short.stderr
    wild = _serve(tmp_path, FIBRIL_ALLOWED_ORIGINS='["*"]')
    assert wild.returncode == 1 and "no wildcard" in wild.stderr, wild.stderr


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A loopback console with a token set (reads stay open, as documented)."""
    s = start_server(tmp_path_factory.mktemp("auth") / "data",
                     {"FIBRIL_API_TOKEN": TOKEN, "FIBRIL_VISER_ENABLED": "false"})
    try:
        yield s
    finally:
        s.stop()


def _bearer(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_writes_need_the_token(srv: ServerProcess) -> None:
    body = {"label": "fibril-auth-1", "length_um": 50.0}
    with srv.client() as c:
        missing = c.post("/api/samples", json=body)
        assert missing.status_code == 401
        assert missing.headers["www-authenticate"].startswith("Bearer")
        assert "Authorization: Bearer <token>" in missing.json()["detail"]
        wrong = c.post("/api/samples", json=body, headers=_bearer("not-the-token"))
        assert wrong.status_code == 401 and 'error="invalid_token"' in wrong.headers["www-authenticate"]
        assert "wrong" in wrong.json()["detail"]
        basic = c.post("/api/samples", json=body, headers={"Authorization": f"Basic {TOKEN}"})
        assert basic.status_code == 401
        assert c.get("/api/samples").json() == [], "refused writes store nothing"

        ok = c.post("/api/samples", json=body, headers=_bearer())
        assert ok.status_code == 201, ok.text
        sid = ok.json()["id"]
        assert c.patch(f"/api/samples/{sid}", json={"notes": "x"}).status_code == 401
        assert c.delete(f"/api/samples/{sid}").status_code == 401
        assert c.get(f"/api/samples/{sid}").json()["notes"] is None
        assert c.patch(f"/api/samples/{sid}", json={"notes": "x"}, headers=_bearer()).json()["notes"] == "x"
        assert c.delete(f"/api/samples/{sid}", headers=_bearer()).status_code == 204
        assert c.get(f"/api/samples/{sid}").status_code == 404


def test_estop_without_token_does_not_reach_the_rig(srv: ServerProcess) -> None:
    with srv.client() as c:
        assert c.post("/api/rig/estop").status_code == 401
        assert c.get("/api/rig").json()["rig"]["state"] == "idle"
        assert c.post("/api/rig/estop", headers=_bearer()).status_code == 200
        assert c.get("/api/rig").json()["rig"]["state"] == "estopped"
        assert c.post("/api/rig/rearm").status_code == 401
        assert c.get("/api/rig").json()["rig"]["state"] == "estopped"
        assert c.post("/api/rig/rearm", headers=_bearer()).status_code == 200
        deadline = time.monotonic() + 5
        while c.get("/api/rig").json()["rig"]["state"] != "idle":
            assert time.monotonic() < deadline, "the rig did not re-arm"
            time.sleep(0.01)


def test_reads_stay_open_on_loopback(srv: ServerProcess) -> None:
    with srv.client() as c:
        for path in ("/api/health", "/api/samples", "/api/runs", "/api/protocols", "/api/rig", "/openapi.json", "/"):
            assert c.get(path).status_code == 200, path
        doc = c.get("/openapi.json").json()
    assert doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    post = doc["paths"]["/api/samples"]["post"]
    assert post["security"] == [{"bearer": []}] and {"401", "403", "413"} <= set(post["responses"])
    assert "security" not in doc["paths"]["/api/samples"]["get"]


def _first_frame(url: str, **kw: object) -> dict[str, object]:
    with connect(url, open_timeout=10, **kw) as ws:  # type: ignore[arg-type]
        return orjson.loads(ws.recv(timeout=10))  # type: ignore[no-any-return]


def _refused_code(url: str, **kw: object) -> tuple[int | None, str]:
    with connect(url, open_timeout=10, **kw) as ws:  # type: ignore[arg-type]
        with pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=10)
    rcvd = info.value.rcvd
    return (rcvd.code, rcvd.reason) if rcvd else (None, "")


def test_websocket_needs_the_token(srv: ServerProcess) -> None:
    code, reason = _refused_code(srv.ws_url)
    assert code == 1008 and "token" in reason
    code, _ = _refused_code(srv.ws_url + "?token=wrong-token")
    assert code == 1008
    code, _ = _refused_code(srv.ws_url, additional_headers=_bearer("wrong-token"))
    assert code == 1008
    assert _first_frame(srv.ws_url + f"?token={TOKEN}")["type"] == "state"
    assert _first_frame(srv.ws_url, additional_headers=_bearer())["type"] == "state"
    assert TOKEN not in srv.log(), "the query token is redacted from the server log"
    assert "token=***" in srv.log()


def test_foreign_browser_origins_are_refused(srv: ServerProcess) -> None:
    evil = {"Origin": "http://evil.example", **_bearer()}
    with srv.client() as c:
        r = c.post("/api/rig/estop", headers=evil)
        assert r.status_code == 403 and "FIBRIL_ALLOWED_ORIGINS" in r.json()["detail"]
        assert c.get("/api/rig").json()["rig"]["state"] == "idle"
        own = {"Origin": srv.url, **_bearer()}
        r = c.post("/api/samples", json={"label": "same-origin"}, headers=own)
        assert r.status_code == 201, r.text
        assert "access-control-allow-origin" not in c.get("/api/samples", headers={"Origin": "http://evil.example"}).headers
    code, reason = _refused_code(srv.ws_url + f"?token={TOKEN}", origin="http://evil.example")
    assert code == 1008 and "origin" in reason
    assert _first_frame(srv.ws_url + f"?token={TOKEN}", origin=srv.url)["type"] == "state"


def test_protected_reads_when_asked(tmp_path: Path) -> None:
    s = start_server(tmp_path / "data", {"FIBRIL_API_TOKEN": TOKEN, "FIBRIL_PROTECT_READS": "true",
                                         "FIBRIL_VISER_ENABLED": "false"})
    try:
        with s.client() as c:
            r = c.get("/api/samples")
            assert r.status_code == 401 and "reads" in r.json()["detail"]
            assert c.get("/api/samples", headers=_bearer()).status_code == 200
            assert c.get("/api/health").status_code == 200, "health stays open for monitoring"
            assert c.get("/").status_code == 200, "the dashboard page loads so it can ask for the token"
            doc = c.get("/openapi.json").json()
        assert doc["paths"]["/api/samples"]["get"]["security"] == [{"bearer": []}]
    finally:
        s.stop()


def _raw_get(srv: ServerProcess, target: str) -> tuple[int, bytes]:
    """GET with the target sent byte for byte (no client-side path normalisation)."""
    with socket.create_connection(("127.0.0.1", srv.port), timeout=10) as sock:
        sock.sendall(f"GET {target} HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nConnection: close\r\n\r\n".encode())
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    status = int(data.split(b" ", 2)[1])
    return status, data.partition(b"\r\n\r\n")[2]


@pytest.mark.parametrize("target", [
    "/../pyproject.toml", "/..%2fpyproject.toml", "/%2e%2e/pyproject.toml", "/%2e%2e%2fpyproject.toml",
    "/js/../../pyproject.toml", "/..%5cpyproject.toml", "/....//pyproject.toml", "/%252e%252e/pyproject.toml",
    "/..%2f..%2f..%2fetc%2fpasswd", "//etc/passwd",
])
def test_static_files_cannot_escape_static(srv: ServerProcess, target: str) -> None:
    status, body = _raw_get(srv, target)
    assert status in (400, 404), (target, status)
    assert b"[project]" not in body and b"root:" not in body


def test_static_files_are_served(srv: ServerProcess) -> None:
    status, body = _raw_get(srv, "/")
    assert status == 200 and b"<" in body
    with httpx.Client(base_url=srv.url) as c:
        assert c.get("/no-such-file.js").status_code == 404
