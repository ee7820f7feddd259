"""x–y charts draw what happened, and every chart exports (real Chromium through Playwright, realistic twin).

A DMA run's force–strain chart on its run page: the strain it is given goes back and forth (one swing per half
cycle), and the path the chart drew through it does too, in time order (uPlot's `paths.linear()` would keep the
min and max of each pixel column and draw vertical strokes; the chart records the pixel points it drew). A
screenshot is saved. Its PNG export downloads a PNG, its SVG export an SVG whose polyline swings as well. The
analysis card shows the moduli with their uncertainty (the sample states its diameter's).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from conftest import ServerProcess, start_server, wait_status
from test_dashboard import ARTIFACTS, Tab

pytestmark = pytest.mark.browser

DMA = {"kind": "dma", "mean_uN": 2.5, "amplitude_uN": 0.4, "frequencies_hz": [2.0, 5.0], "cycles": 6, "preload_s": 1.0}
SWINGS_AT_LEAST = 2 * 3 * 2  # two swings per cycle, at least the cycles after the analysis's 3 skipped, two frequencies


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = start_server(tmp_path_factory.mktemp("dash-plots") / "data", {"FIBRIL_WATCHDOG_S": "5", "FIBRIL_TWIN_MODEL": "realistic"})
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def dma_run(console: ServerProcess) -> dict[str, Any]:
    with console.client() as api:
        r = api.post("/api/samples", json={"label": "P-1", "diameter_nm": 300, "diameter_u_nm": 30,
                                           "diameter_method": "AFM", "length_um": 50})
        assert r.status_code == 201, r.text
        r = api.post("/api/runs", json={"sample_id": r.json()["id"], "protocol": DMA})
        assert r.status_code == 201, r.text
        run = wait_status(api, r.json()["id"], {"completed", "aborted", "failed"}, timeout=90)
        assert run["status"] == "completed", run["failure_reason"]
        return run


@pytest.fixture
def tab(browser: Any, console: ServerProcess) -> Iterator[Tab]:
    """A 1366×768 tab that may download; at the end it must have logged no error."""
    context = browser.new_context(viewport={"width": 1366, "height": 768}, accept_downloads=True)
    t = Tab(context, console.url)
    try:
        yield t
        assert t.errors == [], "the dashboard logged errors"
    finally:
        context.close()


def swings(xs: list[float], threshold: float) -> int:
    """Reversals of direction of xs: each once x has come back by more than `threshold` from its last extreme."""
    count, direction, extreme = 0, 0, xs[0]
    for x in xs[1:]:
        if direction == 0:
            if abs(x - extreme) > threshold:
                direction, extreme = (1 if x > extreme else -1), x
        elif (x - extreme) * direction > 0:
            extreme = x
        elif abs(x - extreme) > threshold:
            count, direction, extreme = count + 1, -direction, x
    return count


def test_swings_counts_reversals_not_noise() -> None:
    assert swings([0, 1, 2, 3, 2.9, 3.1, 4], 0.5) == 0  # a ramp with noise goes one way
    assert swings([0, 1, 0, 1, 0], 0.5) == 3  # up, then three turns


def test_a_dma_runs_force_strain_chart_draws_loops_and_exports(tab: Tab, dma_run: dict[str, Any]) -> None:
    page = tab.open(f"#/runs/{dma_run['id']}")
    box = "#run-chart-force-strain"
    page.wait_for_selector(f"{box}[data-points]")
    page.wait_for_function(f"document.querySelector('{box}').chart.u.drawnPaths !== undefined")
    given = page.evaluate(f"(() => {{ const u = document.querySelector('{box}').chart.u; return [u.data[1][0], u.data[1][1]]; }})()")
    drawn = page.evaluate(f"(() => document.querySelector('{box}').chart.u.drawnPaths[1])()")
    strain, force = given
    # The page draws the run's whole-run view (2000 points, each bucket's extremes kept): the same the API gives.
    view = httpx.get(f"{tab.base}/api/runs/{dma_run['id']}/data",
                     params={"format": "json", "max_points": 2000}, timeout=30).json()["data"]
    assert len(strain) == len(force) == len(view["strain_pct"]) <= dma_run["stored_ticks"]
    np.testing.assert_allclose(strain, view["strain_pct"], rtol=1e-12, atol=1e-12)
    # The strain amplitude of the sweep (the analysis's), as the chart's unit (%): a swing is half of it back.
    amplitude_pct = min(p["strain_amplitude"] for p in dma_run["results"]["analysis"]["points"]) * 100
    assert swings(strain, amplitude_pct) >= SWINGS_AT_LEAST, "the data the chart is given go back and forth"
    # The drawn path: device pixels, x to the right; a swing of the strain amplitude spans many pixels.
    dx, dy = drawn
    assert len(dx) == len(dy) > 2 * SWINGS_AT_LEAST
    span_px = max(dx) - min(dx)
    span_pct = max(strain) - min(strain)
    assert swings(dx, amplitude_pct / span_pct * span_px) >= SWINGS_AT_LEAST, "the drawn path goes back and forth"
    ARTIFACTS.mkdir(exist_ok=True)
    page.locator(box).screenshot(path=str(ARTIFACTS / "dma-force-strain-loops.png"))

    with page.expect_download() as info:
        page.click(f"{box} .chart-export-png")
    png = info.value
    assert png.suggested_filename == "force-vs-strain.png"
    assert Path(png.path()).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with page.expect_download() as info:
        page.click(f"{box} .chart-export-svg")
    svg = info.value
    assert svg.suggested_filename == "force-vs-strain.svg"
    text = Path(svg.path()).read_text(encoding="utf-8")
    assert text.startswith("<svg") and "Force vs strain" in text and "strain [%]" in text
    polyline = text.split('<polyline', 1)[1].split('points="', 1)[1].split('"', 1)[0]
    xs = [float(p.split(",")[0]) for p in polyline.split()]
    assert swings(xs, amplitude_pct / span_pct * (max(xs) - min(xs))) >= SWINGS_AT_LEAST

    # Every chart of the page has both exports.
    n_charts = page.locator(".chart").count()
    assert n_charts >= 8 and page.locator(".chart .chart-export-png").count() == n_charts
    assert page.locator(".chart .chart-export-svg").count() == n_charts

    # The moduli carry their uncertainty (the sample's 10 % diameter: 20 % on a stress at least).
    page.wait_for_selector('#analysis-dma-table [data-key="storage"]')
    cell = page.text_content('#analysis-dma-table [data-key="storage"]') or ""
    value, u = (float(s.split()[0]) for s in cell.split("±"))
    assert u / value == pytest.approx(0.2, rel=0.05), cell

