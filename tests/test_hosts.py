"""DNS rebinding: the Host header is checked against the console's names, the Origin against the allowed origins.

A page on evil.example whose name the attacker's DNS makes resolve to 127.0.0.1 reaches the console with
`Host: evil.example:<port>` and `Origin: http://evil.example:<port>`: a request whose Origin equals its own Host.
The console must refuse it (400 for HTTP, close 1008 for a websocket) whatever the Origin says; requests naming
the console by a loopback name, its configured host or an entry of FIBRIL_ALLOWED_HOSTS go through.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import orjson
import pytest
from pydantic import ValidationError
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from conftest import free_port, in_process_settings, start_server

PORT = 8304
EVIL = f"evil.example:{PORT}"


def _client(tmp_path: Path, **overrides: object) -> Any:
    from fastapi.testclient import TestClient

    from app.api import create_app

    return TestClient(create_app(in_process_settings(tmp_path / "data", port=PORT, **overrides)),
                      base_url=f"http://127.0.0.1:{PORT}")


@pytest.fixture
def client(tmp_path: Path) -> Iterator[Any]:
    with _client(tmp_path, allowed_hosts=["lab-pc", "proxy.example:443"]) as c:
        yield c


def _rig_state(c: Any) -> str:
    return str(c.get("/api/rig").json()["rig"]["state"])


def test_a_rebound_name_is_refused_for_writes_reads_and_pages(client: Any) -> None:
    rebound = {"Host": EVIL, "Origin": f"http://{EVIL}"}
    r = client.post("/api/rig/estop", headers=rebound)
    assert r.status_code == 400, r.text
    detail = r.json()["detail"]
    assert "evil.example" in detail and "FIBRIL_ALLOWED_HOSTS" in detail and "DNS rebinding" in detail, detail
    assert f"127.0.0.1:{PORT}" in detail, "the refusal names the hosts the console answers to"
    assert _rig_state(client) == "idle", "a refused e-stop never reaches the rig"
    r = client.post("/api/samples", json={"label": "rebound"}, headers={"Host": EVIL})
    assert r.status_code == 400
    assert client.get("/api/samples").json() == [], "nothing is stored"
    for path in ("/api/samples", "/api/rig", "/api/health", "/", "/openapi.json"):
        assert client.get(path, headers={"Host": EVIL}).status_code == 400, path


@pytest.mark.parametrize("host", [f"127.0.0.1:{PORT}", f"localhost:{PORT}", f"[::1]:{PORT}", f"LOCALHOST:{PORT}",
                                  "lab-pc", f"lab-pc:{PORT}", "lab-pc:8080", "proxy.example:443"])
def test_loopback_names_on_the_port_and_the_allowed_hosts_are_answered(client: Any, host: str) -> None:
    assert client.get("/api/rig", headers={"Host": host}).status_code == 200


@pytest.mark.parametrize("host", [f"localhost:{PORT + 1}", "localhost", f"127.0.0.2:{PORT}", "proxy.example",
                                  "proxy.example:80", f"lab-pc.evil.example:{PORT}", "", "lab-pc:99999",
                                  f"127.0.0.1:{PORT}@evil.example", f"evil.example/{PORT}"])
def test_other_hosts_wrong_ports_and_malformed_hosts_are_refused(client: Any, host: str) -> None:
    assert client.get("/api/rig", headers={"Host": host}).status_code == 400


def test_origin_is_checked_against_the_allowed_origins_not_the_host(client: Any) -> None:
    own = f"127.0.0.1:{PORT}"
    for origin in (f"http://localhost:{PORT}", f"http://[::1]:{PORT}", f"https://127.0.0.1:{PORT}", "http://lab-pc:8080"):
        r = client.post("/api/samples", json={"label": f"from {origin}"}, headers={"Host": own, "Origin": origin})
        assert r.status_code == 201, (origin, r.text)
    for origin in (f"http://evil.example:{PORT}", f"http://localhost:{PORT + 1}", "http://localhost", "null",
                   f"file://localhost:{PORT}", "http://proxy.example"):
        r = client.post("/api/rig/estop", headers={"Host": own, "Origin": origin})
        assert r.status_code == 403, (origin, r.text)
        assert "FIBRIL_ALLOWED_ORIGINS" in r.json()["detail"]
    # An allowed Host does not make its own Origin allowed unless the host list allows it:
    r = client.post("/api/rig/estop", headers={"Host": "lab-pc:8080", "Origin": "http://lab-pc:8080"})
    assert r.status_code == 200 and _rig_state(client) == "estopped"


def test_configured_origins_are_allowed_too(tmp_path: Path) -> None:
    with _client(tmp_path, allowed_origins=["http://editor.lab:3000"]) as c:
        ok = c.post("/api/samples", json={"label": "o"}, headers={"Origin": "http://editor.lab:3000"})
        assert ok.status_code == 201, ok.text
        assert c.post("/api/samples", json={"label": "p"}, headers={"Origin": "http://editor.lab:3001"}).status_code == 403


def test_the_configured_host_is_answered_on_the_port(tmp_path: Path) -> None:
    with _client(tmp_path, host="192.0.2.7", api_token="s3cret-token-for-tests") as c:
        assert c.get("/api/health", headers={"Host": f"192.0.2.7:{PORT}"}).status_code == 200
        assert c.get("/api/health", headers={"Host": "192.0.2.7:80"}).status_code == 400


def _ws_close(c: Any, url: str, **headers: str) -> tuple[int, str]:
    with c.websocket_connect(url, headers=headers) as ws:
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_text()
    return info.value.code, str(info.value.reason)


def test_a_websocket_on_a_rebound_name_is_refused(client: Any) -> None:
    with pytest.raises(WebSocketDenialResponse) as denied:
        with client.websocket_connect(f"ws://{EVIL}/ws/live", headers={"origin": f"http://{EVIL}"}) as ws:
            ws.receive_text()
    assert denied.value.status_code == 400
    detail = denied.value.json()["detail"]
    assert "evil.example" in detail and "FIBRIL_ALLOWED_HOSTS" in detail, detail
    code, reason = _ws_close(client, f"ws://127.0.0.1:{PORT}/ws/live", origin=f"http://{EVIL}")
    assert code == 1008 and "origin" in reason
    with client.websocket_connect(f"ws://localhost:{PORT}/ws/live", headers={"origin": f"http://127.0.0.1:{PORT}"}) as ws:
        assert orjson.loads(ws.receive_text())["type"] == "state"


@pytest.mark.parametrize("entry", ["*", "*.lab", "http://lab-pc", "lab-pc/x", "lab-pc:x", "lab pc", "[::zz]", ""])
def test_bad_allowed_hosts_refuse_to_start(entry: str) -> None:
    from app.settings import Settings

    with pytest.raises(ValidationError, match="allowed host"):
        Settings(allowed_hosts=[entry], viser_enabled=False)


def test_the_3d_view_never_serves_off_loopback_even_with_a_token() -> None:
    from app.settings import Settings, SettingsError

    with pytest.raises((SettingsError, ValidationError), match="3D view checks neither"):
        Settings(viser_host="0.0.0.0", api_token="s3cret-token-for-tests")
    Settings(viser_host="0.0.0.0", api_token="s3cret-token-for-tests", viser_enabled=False)


def test_a_real_server_refuses_rebound_requests_and_websocket_upgrades(tmp_path: Path) -> None:
    srv = start_server(tmp_path / "data", {"FIBRIL_VISER_ENABLED": "false"})
    try:
        evil = f"evil.example:{srv.port}"
        with srv.client() as c:
            r = c.post("/api/rig/estop", headers={"Host": evil, "Origin": f"http://{evil}"})
            assert r.status_code == 400 and "FIBRIL_ALLOWED_HOSTS" in r.json()["detail"], r.text
            assert c.get("/api/rig").json()["rig"]["state"] == "idle"
        # The browser's view of a rebinding: the URL names evil.example, the socket reaches 127.0.0.1.
        sock = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        try:
            with pytest.raises(InvalidStatus) as info:
                with connect(f"ws://{evil}/ws/live", sock=sock, origin=f"http://{evil}", open_timeout=10) as ws:  # type: ignore[arg-type]
                    ws.recv(timeout=10)
        finally:
            sock.close()
        assert info.value.response.status_code == 400, info.value
        assert b"FIBRIL_ALLOWED_HOSTS" in info.value.response.body
        with connect(srv.ws_url, origin=srv.url, open_timeout=10) as ws:  # type: ignore[arg-type]
            assert orjson.loads(ws.recv(timeout=10))["type"] == "state"
        assert httpx.get(srv.url + "/api/health", headers={"Host": f"localhost:{srv.port}"}).status_code == 200
    finally:
        srv.stop()


def test_port_zero_answers_on_the_port_it_bound(tmp_path: Path) -> None:
    """With FIBRIL_PORT=0 the console's port is the one the request came in on."""
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data", port=0)), base_url="http://127.0.0.1:80") as c:
        assert c.get("/api/health").status_code == 200
        assert c.get("/api/health", headers={"Host": f"127.0.0.1:{free_port()}"}).status_code == 400
