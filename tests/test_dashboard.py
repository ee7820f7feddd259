"""The browser dashboard in real Chromium (Debian's package, driven by Playwright), against a real console process."""

from __future__ import annotations

import csv
import io
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from conftest import ROOT, ServerProcess, start_server, wait_status

pytestmark = pytest.mark.browser

ARTIFACTS = ROOT / "artifacts"
# A long watchdog: on a loaded test machine a scheduling stall must not fail the runs these tests
# watch (the watchdog has its own tests); everything else is the console as shipped.
SERVER_ENV = {"FIBRIL_WATCHDOG_S": "5", "FIBRIL_VISER_ENABLED": "true"}  # the page embeds the 3D view


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = start_server(tmp_path_factory.mktemp("dash") / "data", SERVER_ENV)
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def api(console: ServerProcess) -> Iterator[httpx.Client]:
    with console.client() as c:
        yield c


class Tab:
    """A browser tab on the console that records console errors and uncaught exceptions.

    Chromium logs every 4xx answer as "Failed to load resource"; a test that provokes one on
    purpose names its status in `expected_status` and only those lines are let through.
    """

    def __init__(self, context: Any, base: str, expected_status: tuple[int, ...] = ()) -> None:
        self.page = context.new_page()
        self.base = base
        self.errors: list[str] = []
        self.expected = re.compile(rf"^Failed to load resource: the server responded with a status of ({'|'.join(map(str, expected_status))}) ") \
            if expected_status else None
        self.page.on("console", self._console)
        self.page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))

    def _console(self, m: Any) -> None:
        if m.type != "error" or (self.expected is not None and self.expected.match(m.text)):
            return
        self.errors.append(f"console.{m.type}: {m.text}")

    def open(self, route: str) -> Any:
        self.page.goto(f"{self.base}/{route}")
        return self.page


@pytest.fixture
def tabs(browser: Any, console: ServerProcess) -> Iterator[Any]:
    """Opens tabs in one browser context (1366×768); at the end, no tab may have logged an error."""
    context = browser.new_context(viewport={"width": 1366, "height": 768}, accept_downloads=True)
    opened: list[Tab] = []

    def new_tab(base: str = console.url, expected_status: tuple[int, ...] = ()) -> Tab:
        t = Tab(context, base, expected_status)
        opened.append(t)
        return t

    try:
        yield new_tab
        errors = [e for t in opened for e in t.errors]
        assert errors == [], "the dashboard logged errors"
    finally:
        context.close()


def _sample(api: httpx.Client, label: str, length_um: float = 20.0) -> int:
    r = api.post("/api/samples", json={"label": label, "length_um": length_um, "diameter_nm": 250})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _count(page: Any) -> int:
    return int(page.get_attribute("#live-received", "data-count") or 0)


def _wait_form(page: Any) -> None:
    page.wait_for_selector("#p-step-step_uN")
    page.wait_for_function("document.querySelectorAll('#sample-select option').length > 1")


def _ensure_idle(api: httpx.Client) -> None:
    rig = api.get("/api/rig").json()["rig"]
    if rig["state"] in ("estopped", "fault"):
        api.post("/api/rig/rearm")
    deadline = time.monotonic() + 10
    while api.get("/api/rig").json()["rig"]["state"] != "idle" and time.monotonic() < deadline:
        time.sleep(0.05)


def test_register_sample_run_a_step_and_find_it(tabs: Any, api: httpx.Client) -> None:
    """Register a sample, start a step run on the twin, watch it live in two tabs, find it on the sample's page."""
    _ensure_idle(api)
    tab = tabs()
    page = tab.open("#/samples")
    page.fill("#new-sample-label", "tendon-A1")
    page.fill("#new-sample-species", "mouse")
    page.fill("#new-sample-tissue", "tail tendon")
    page.fill("#new-sample-diameter_nm", "250")
    page.fill("#new-sample-length_um", "20")
    page.click("#create-sample-btn")
    page.wait_for_url(re.compile(r"#/samples/\d+$"))
    sample_id = int(page.url.rsplit("/", 1)[1])
    stored = api.get(f"/api/samples/{sample_id}").json()
    assert (stored["label"], stored["species"], stored["tissue"]) == ("tendon-A1", "mouse", "tail tendon")
    assert stored["diameter_nm"] == 250 and stored["length_um"] == 20
    # The list finds it by a part of its label.
    page.goto(f"{tab.base}/#/samples")
    page.fill("#search-label", "don-a")
    page.wait_for_selector(f'#samples-body tr[data-sample-id="{sample_id}"]')

    # Edit it on its page.
    page.goto(f"{tab.base}/#/samples/{sample_id}")
    page.wait_for_function("document.querySelector('#edit-sample-label')?.value === 'tendon-A1'")
    page.fill("#edit-sample-notes", "glued at both ends, 21 °C")
    page.click("#save-sample-btn")
    page.wait_for_selector("#edit-sample .actions span:text('saved')")
    assert api.get(f"/api/samples/{sample_id}").json()["notes"] == "glued at both ends, 21 °C"
    page.click("#run-sample-btn")
    page.wait_for_url(re.compile(r"#/live$"))
    _wait_form(page)
    assert page.input_value("#sample-select") == str(sample_id)
    page.fill("#p-step-step_at_s", "1")
    page.fill("#p-step-duration_s", "3")
    page.fill("#p-step-step_uN", "0.5")

    other = tabs()  # a second tab sees the same live state
    other_page = other.open("#/live")
    other_page.wait_for_selector("#conn-badge[data-state=ok]")
    page.wait_for_selector("#conn-badge[data-state=ok]")

    page.click("#start-btn")
    page.wait_for_selector("#live-status[data-state=running]")
    page.wait_for_function("Number(document.querySelector('#live-received').dataset.count) > 200")
    first, points_first = _count(page), int(page.get_attribute("#chart-force", "data-points") or 0)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-live-run.png"))
    page.wait_for_timeout(600)
    second, points_second = _count(page), int(page.get_attribute("#chart-force", "data-points") or 0)
    assert second > first and points_second > points_first, "the live chart did not grow during the run"
    assert _count(other_page) > 0
    assert other_page.text_content("#run-badge").startswith("run ")

    for p in (page, other_page):
        p.wait_for_selector("#live-status[data-state=completed]", timeout=30_000)
    run_id = int(page.get_attribute("#live-run", "data-run-id") or 0)
    run = api.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "completed" and run["sample_id"] == sample_id
    page.wait_for_selector("#live-results table")
    # Every tick reaches the tab (the last frame may come just after the "completed" event) unless a gap notice says otherwise.
    assert run["stored_ticks"] == run["expected_ticks"] == 3000
    page.wait_for_function("Number(document.querySelector('#live-received').dataset.count) >= 3000"
                           " || !document.querySelector('#gap-notice').hidden", timeout=5000)
    if page.locator("#gap-notice").is_hidden():
        assert _count(page) == run["stored_ticks"]
    assert "completed" in page.text_content("#run-badge")
    lateness = page.text_content("#live-lateness")
    assert lateness.endswith("µs") and page.text_content("#live-late-ticks") == str(run["timing"]["ticks_late_over_period"])

    # The 3D rig view is embedded: the viser client loads in the iframe and draws into its canvas.
    view_url = api.get("/api/rig").json()["view"]["url"]
    page.click("#view3d summary")
    page.wait_for_selector(f'#view3d-frame[src="{view_url}"]')
    page.frame_locator("#view3d-frame").locator("canvas").first.wait_for(timeout=30_000)

    # The sample's page lists the run with its key results.
    page.goto(f"{tab.base}/#/samples/{sample_id}")
    row = page.locator(f'#sample-runs tr[data-run-id="{run_id}"]')
    row.wait_for()
    assert row.get_attribute("data-status") == "completed"
    text = row.text_content()
    kr = run["key_results"]
    max_force = float(format(kr["max_force_uN"], ".4g"))  # the page shows 4 significant digits
    assert f"max force {max_force:g} µN" in text
    assert "overshoot (raw, vs command)" in text and "rise time" in text
    assert f"settling (band ± {float(format(kr['settling_band_uN'] * 1e3, '.3g')):g} nN)" in text
    assert "overshoot (smoothed, 11 ms avg)" in text

    # The run's page draws the stored run and downloads every tick.
    row.locator("a").first.click()
    page.wait_for_url(re.compile(rf"#/runs/{run_id}$"))
    page.wait_for_selector(f'#run-data-status[data-n="{run["stored_ticks"]}"]')
    # 3000 ticks: a 2000-point view of the whole run (each bucket's min and max), every tick once zoomed in.
    points = page.get_attribute("#run-data-status", "data-points")
    assert points is not None and int(points) <= 2000 and page.get_attribute("#run-data-status", "data-decimated") == "true"
    assert page.get_attribute("#run-chart-force", "data-points") == points
    assert page.get_attribute("#run-chart-force-strain", "data-points") == points
    # The suite's servers run the paper's twin, where the paper's MEC runs in place of auto.
    assert "Step" in page.text_content("h2") and "2-DOF + MEC" in page.text_content("h2")
    metrics = page.text_content("#run-metrics")
    assert "lateness p99" in metrics and "max force" in metrics
    with page.expect_download() as dl:
        page.click("#download-csv")
    rows = [r for r in csv.reader(io.StringIO(Path(dl.value.path()).read_text())) if not (r and r[0].startswith("#"))]
    assert rows[0][:3] == ["seq", "t_s", "f_cmd_uN"] and len(rows) == run["stored_ticks"] + 1


def test_invalid_protocol_value_shows_the_server_message_by_the_field(tabs: Any, api: httpx.Client) -> None:
    """Form limits stop out-of-schema values; values only the rig refuses come back from the server, next to their field."""
    _ensure_idle(api)
    sid = _sample(api, "bad-protocol")
    tab = tabs(expected_status=(422,))
    page = tab.open("#/live")
    _wait_form(page)
    page.select_option("#sample-select", str(sid))
    runs_before = len(api.get("/api/runs").json())

    # Beyond the schema's maximum: the form refuses it without asking the server.
    page.fill("#p-step-step_uN", "5000")
    page.click("#start-btn")
    assert page.text_content('[data-error-for="step_uN"]') == "must be at most 1000 µN"
    assert len(api.get("/api/runs").json()) == runs_before

    # Inside the schema but above the rig's force limit: the server's 422 message, by the field.
    body = {"sample_id": sid, "protocol": {"kind": "step", "step_uN": 50}}
    expected = api.post("/api/runs", json=body).json()["detail"][0]["msg"]
    page.fill("#p-step-step_uN", "50")
    page.click("#start-btn")
    err = page.locator('[data-error-for="step_uN"]')
    err.wait_for()
    page.wait_for_function("document.querySelector('[data-error-for=\"step_uN\"]').textContent.includes('limit')")
    assert err.text_content() == expected and "20 µN" in expected
    assert page.locator('[data-field="step_uN"]').get_attribute("class") == "field invalid"
    assert len(api.get("/api/runs").json()) == runs_before

    # A rule across fields (the step after the end): the server names it; the field it starts with shows it.
    page.fill("#p-step-step_uN", "0.5")
    page.fill("#p-step-step_at_s", "5")
    page.fill("#p-step-duration_s", "4")
    page.click("#start-btn")
    page.wait_for_function("document.querySelector('[data-error-for=\"step_at_s\"]').textContent.length > 0")
    assert "step_at_s must be before duration_s" in page.text_content('[data-error-for="step_at_s"]')
    assert len(api.get("/api/runs").json()) == runs_before

    # A list field (DMA frequencies): the form checks each value, the server names the one the loop cannot sample.
    page.select_option("#protocol-kind", "dma")
    page.fill("#p-dma-frequencies_hz", "1, 600")
    page.click("#start-btn")
    assert page.text_content('[data-error-for="frequencies_hz"]') == "value 2 (600) must be at most 500 Hz"
    page.fill("#p-dma-frequencies_hz", "1, 60")
    page.click("#start-btn")
    page.wait_for_function("document.querySelector('[data-error-for=\"frequencies_hz\"]').textContent.includes('ticks')")
    expected = api.post("/api/runs", json={"sample_id": sid, "protocol": {"kind": "dma", "frequencies_hz": [1, 60]}}).json()
    assert page.text_content('[data-error-for="frequencies_hz"]') == f"value 2: {expected['detail'][0]['msg']}"
    assert len(api.get("/api/runs").json()) == runs_before

    # A nominal model the MEC cannot run (a 1000 N/m cantilever puts its estimator's poles outside the
    # unit circle): the server's reason shows on the controller form.
    page.fill("#p-dma-frequencies_hz", "1, 5")
    page.select_option("#ctrl-kind", "2dof-mec")
    page.fill("#ctrl-nominal-kc_n_per_m", "1000")
    page.click("#start-btn")
    ctrl_error = page.locator("#controller-form .form-error").first
    page.wait_for_function("[...document.querySelectorAll('#controller-form .form-error')].some(e => e.textContent.includes('unstable'))")
    assert "MEC force estimator" in (ctrl_error.text_content() or "")
    assert len(api.get("/api/runs").json()) == runs_before


def test_estop_during_a_run_aborts_it_and_keeps_its_data(tabs: Any, api: httpx.Client) -> None:
    """Ctrl+Space (even while typing in a field) and the E-STOP button end runs as aborted; every tick so far is stored."""
    _ensure_idle(api)
    sid = _sample(api, "estop")
    tab = tabs()
    page = tab.open("#/live")
    _wait_form(page)
    page.select_option("#sample-select", str(sid))
    page.fill("#p-step-step_at_s", "0.5")
    page.fill("#p-step-duration_s", "30")
    previous: int | None = None
    for how in ("shortcut", "button"):
        page.wait_for_selector("#rig-badge[data-state=idle]")
        page.click("#start-btn")
        page.wait_for_selector("#live-status[data-state=running]")
        # The page's counters may still show the previous run for a frame: wait for this run's 300 ticks first.
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            live = api.get("/api/rig").json().get("run") or {}
            if live.get("id") not in (None, previous) and live.get("elapsed_ticks", 0) > 300:
                break
            time.sleep(0.05)
        page.wait_for_function("Number(document.querySelector('#live-received').dataset.count) > 300")
        run_id = int(page.get_attribute("#live-run", "data-run-id") or 0)
        assert run_id == live.get("id") and run_id != previous
        previous = run_id
        if how == "shortcut":
            page.focus("#p-step-preload_uN")
            page.keyboard.press("Control+Space")
        else:
            page.click("#estop-btn")
        page.wait_for_selector("#live-status[data-state=aborted]")
        page.wait_for_selector("#rig-badge[data-state=estopped]")
        assert page.is_visible("#rearm-btn")
        run = wait_status(api, run_id, {"aborted", "completed", "failed"})
        assert run["status"] == "aborted"
        assert 300 <= run["stored_ticks"] < run["expected_ticks"]
        data = api.get(f"/api/runs/{run_id}/data", params={"format": "json"}).json()
        assert data["n"] == run["stored_ticks"] and data["data"]["seq"] == list(range(run["stored_ticks"]))
        assert page.get_attribute("#start-btn", "disabled") is not None  # no start while e-stopped
        page.click("#rearm-btn")
        page.wait_for_selector("#rig-badge[data-state=idle]")
        assert page.is_hidden("#rearm-btn")
    assert page.input_value("#p-step-preload_uN") == "0"  # the shortcut typed nothing into the field


def test_a_new_runs_counter_does_not_show_the_previous_run(tabs: Any, api: httpx.Client) -> None:
    """Right after Start, the tick counter is the new run's, even before any of its frames arrive."""
    _ensure_idle(api)
    sid = _sample(api, "counter")
    tab = tabs()
    held: list[Any] = []
    hold = {"on": False}

    page_ws: dict[str, Any] = {}

    def relay(ws: Any) -> None:  # the page's /ws/live through a relay that can hold the console's frames
        page_ws["ws"] = ws
        server = ws.connect_to_server()
        server.on_message(lambda m: held.append(m) if hold["on"] else ws.send(m))
        ws.on_message(server.send)

    tab.page.route_web_socket(re.compile(r".*/ws/live$"), relay)
    page = tab.open("#/live")
    _wait_form(page)
    first = api.post("/api/runs", json={"sample_id": sid, "protocol": {
        "kind": "step", "preload_uN": 0.1, "step_uN": 0.3, "step_at_s": 0.2, "duration_s": 30}}).json()["id"]
    page.wait_for_function("Number(document.querySelector('#live-received').dataset.count) > 300")
    assert int(page.get_attribute("#live-run", "data-run-id") or 0) == first
    api.post(f"/api/runs/{first}/abort")
    wait_status(api, first, {"aborted"})
    page.wait_for_selector("#live-status[data-state=aborted]")
    page.wait_for_selector("#rig-badge[data-state=idle]")
    assert _count(page) > 300

    hold["on"] = True  # from here the page gets no frame: it knows of the new run only from Start's answer
    page.select_option("#sample-select", str(sid))
    page.fill("#p-step-duration_s", "30")
    page.click("#start-btn")
    page.wait_for_function(f"document.querySelector('#live-run').dataset.runId !== '{first}'")
    second = int(page.get_attribute("#live-run", "data-run-id") or 0)
    assert _count(page) == 0, "the counter still shows the previous run's ticks"
    while held:  # hand over what was held, in order (frames arriving meanwhile join the queue), then relay again
        page_ws["ws"].send(held.pop(0))
    hold["on"] = False
    page.wait_for_function("Number(document.querySelector('#live-received').dataset.count) > 0")
    api.post(f"/api/runs/{second}/abort")
    wait_status(api, second, {"aborted"})


def test_token_is_asked_once_and_sent(browser: Any, tmp_path: Path) -> None:
    """With an API token set, the dashboard asks for it once, then streams live and its writes are accepted."""
    token = "s3cret-token-for-test"
    srv = start_server(tmp_path / "data", {**SERVER_ENV, "FIBRIL_API_TOKEN": token})
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    errors: list[str] = []
    try:
        page = context.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"{srv.url}/#/live")
        page.wait_for_selector("#token-dialog[open]")
        page.fill("#token-dialog input", token)
        page.click("#token-dialog button[type=submit]")
        page.wait_for_selector("#conn-badge[data-state=ok]")
        assert page.evaluate("sessionStorage.getItem('fibril.token')") == token
        page.click("#estop-btn")
        page.wait_for_selector("#rig-badge[data-state=estopped]")
        assert page.is_hidden("#token-dialog[open]")  # asked once: the POST used the kept token
        assert errors == []
    finally:
        context.close()
        srv.stop()
