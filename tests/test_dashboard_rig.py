"""The dashboard's rig panel, hold/resume, the running run's own description and the offline state, in real
Chromium against a real console on the realistic twin."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from conftest import ServerProcess, free_port, start_server
from test_dashboard import ARTIFACTS

pytestmark = pytest.mark.browser

SERVER_ENV = {"FIBRIL_WATCHDOG_S": "5", "FIBRIL_TWIN_MODEL": "realistic"}


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = start_server(tmp_path_factory.mktemp("dash-rig") / "data", SERVER_ENV)
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def api(console: ServerProcess) -> Iterator[httpx.Client]:
    with console.client() as c:
        yield c


@pytest.fixture
def page_of(browser: Any) -> Iterator[Any]:
    """New tabs (1366×768) that record console errors; at the end none may have logged one, offline ones aside."""
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    errors: list[str] = []
    allowed = ("Failed to load resource: net::ERR_CONNECTION_REFUSED", "WebSocket connection to")

    def open_page(url: str) -> Any:
        page = context.new_page()
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" and not m.text.startswith(allowed)
                else None)
        page.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
        page.goto(url)
        return page

    try:
        yield open_page
        assert errors == [], "the dashboard logged errors"
    finally:
        context.close()


def _rig(api: httpx.Client) -> dict[str, Any]:
    return api.get("/api/rig").json()["rig"]  # type: ignore[no-any-return]


def _op_done(page: Any, op: str, timeout_ms: int = 60_000) -> None:
    page.wait_for_selector(f"#rig-op-status[data-op={op}][data-status=done]", timeout=timeout_ms)
    page.wait_for_selector("#rig-panel:not([disabled])", timeout=timeout_ms)


def test_the_rig_panel_jogs_tares_unloads_and_finds_the_slack(page_of: Any, api: httpx.Client,
                                                             console: ServerProcess) -> None:
    sid = api.post("/api/samples", json={"label": "panel-F", "diameter_nm": 200, "length_um": 50}).json()["id"]
    page = page_of(f"{console.url}/#/live")
    page.wait_for_selector("#conn-badge[data-state=ok]")
    page.wait_for_function("document.querySelectorAll('#sample-select option').length > 1")
    page.select_option("#sample-select", str(sid))
    x0 = _rig(api)["x_p_um"]
    page.click("#jog-m1")  # down 1 µm: the fibril slack
    _op_done(page, "jog")
    assert _rig(api)["x_p_um"] == pytest.approx(x0 - 1.0, abs=0.01)
    page.click("#jog-p01")
    _op_done(page, "jog")
    assert _rig(api)["x_p_um"] == pytest.approx(x0 - 0.9, abs=0.01)
    page.fill("#jog-target", f"{x0 - 2:.3f}")
    page.click("#jog-go")
    _op_done(page, "jog")
    assert _rig(api)["x_p_um"] == pytest.approx(x0 - 2.0, abs=0.01)

    assert page.text_content("#tare-info") == "never tared"
    page.click("#tare-btn")
    page.wait_for_function("document.querySelector('#tare-info').dataset.tared !== ''")
    tare = _rig(api)["tare"]
    assert tare is not None and "tared" in page.text_content("#tare-info")

    page.click("#unload-btn")
    _op_done(page, "unload")
    page.click("#find-slack-btn")
    page.wait_for_selector("#rig-panel[disabled]")  # busy while the loop searches
    _op_done(page, "find_slack")
    s = api.get(f"/api/samples/{sid}").json()
    assert s["slack_x_p_um"] is not None
    assert f"L0 {float(format(s['slack_length_um'], '.5g')):g} µm" in page.text_content("#rig-op-status")
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-rig-panel.png"))
    page.click("#return-btn")
    _op_done(page, "return")
    assert _rig(api)["x_p_um"] == pytest.approx(s["slack_x_p_um"], abs=0.01)
    page.goto(f"{console.url}/#/samples/{sid}")  # the sample's page shows its slack
    page.wait_for_selector("#sample-slack[data-measured=true]")
    assert f"L0 {float(format(s['slack_length_um'], '.5g')):g} µm" in page.text_content("#sample-slack")


def test_a_script_started_run_shows_its_own_sample_and_protocol_and_holds_from_the_page(
        page_of: Any, api: httpx.Client, console: ServerProcess) -> None:
    sid = api.post("/api/samples", json={"label": "script-F", "diameter_nm": 200, "length_um": 50}).json()["id"]
    page = page_of(f"{console.url}/#/live")  # its form shows a 4 s step by default
    page.wait_for_selector("#conn-badge[data-state=ok]")
    creep = {"kind": "creep", "preload_uN": 0.1, "preload_s": 1.0, "hold_uN": 0.25, "ramp_s": 0.2, "hold_s": 4.0}
    run = api.post("/api/runs", json={"sample_id": sid, "protocol": creep})  # started by a script
    assert run.status_code == 201, run.text
    page.wait_for_selector("#live-run-info[data-sample=script-F][data-kind=creep]")
    info = page.text_content("#live-run-info")
    assert "hold_uN 0.25" in info and "hold_s 4" in info and "controller" in info and "phase" in info
    assert page.is_disabled("#start-btn") and page.is_disabled("#tare-btn") and page.is_disabled("#jog-p1")
    page.click("#hold-btn")
    page.wait_for_selector("#resume-btn:not([hidden])")
    page.wait_for_function("document.querySelector('#live-run-info').textContent.includes('phase held')")
    page.click("#resume-btn")
    page.wait_for_selector("#resume-btn[hidden]", state="attached")
    ended = None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        ended = api.get(f"/api/runs/{run.json()['id']}").json()
        if ended["status"] == "completed":
            break
        time.sleep(0.1)
    assert ended is not None and ended["status"] == "completed"
    kinds = [e["kind"] for e in ended["events"]]
    assert kinds.count("hold") == 1 and kinds.count("resume") == 1


def test_a_stopped_console_shows_offline_within_two_seconds_and_comes_back_live(page_of: Any,
                                                                                  tmp_path: Any) -> None:
    port = free_port()
    srv = start_server(tmp_path / "data", SERVER_ENV, port=port)
    try:
        page = page_of(f"{srv.url}/#/live")
        page.wait_for_selector("#conn-badge[data-state=ok]")
        page.wait_for_selector("#start-btn:not([disabled])")
        srv.stop()
        t0 = time.monotonic()
        page.wait_for_selector("#conn-badge[data-state=offline]", timeout=2000)
        assert time.monotonic() - t0 < 2.0
        assert page.text_content("#conn-badge") == "console offline"
        assert page.is_disabled("#start-btn") and page.is_disabled("#tare-btn") and page.is_disabled("#jog-p1")
        assert page.is_visible("#estop-btn") and page.is_visible("#estop-note")
        assert page.text_content("#rig-badge") == "rig: unknown"
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "dashboard-offline.png"))
        srv = start_server(tmp_path / "data", SERVER_ENV, port=port)
        page.wait_for_selector("#conn-badge[data-state=ok]", timeout=20_000)
        page.wait_for_selector("#start-btn:not([disabled])")
        assert page.is_hidden("#estop-note")
    finally:
        srv.stop()


def test_a_page_opened_after_an_estop_shows_its_reason_and_time_and_clears_on_rearm(
        page_of: Any, api: httpx.Client, console: ServerProcess) -> None:
    assert api.post("/api/rig/estop").status_code == 200
    page = page_of(f"{console.url}/#/live")  # opened after the e-stop
    page.wait_for_function("/^rig estopped: e-stop since \\d/.test(document.querySelector('#live-phase').textContent)")
    assert api.get("/api/rig").json()["rig"]["stop"]["kind"] == "estop"
    assert api.post("/api/rig/rearm").status_code == 200
    page.wait_for_function("document.querySelector('#live-phase').textContent === '–'")
    page.wait_for_selector("#rig-badge[data-state=idle]")
