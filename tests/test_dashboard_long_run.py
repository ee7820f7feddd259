"""The run page of a long run in real Chromium (Playwright): a 2000-point view first, every tick once zoomed in.

A 10-minute run (600 000 ticks) is stored straight into the console's database; its page must ask
for a decimated view of the whole run, draw it, ask again for each window the user drags out until
a window of fewer than 2000 ticks shows every tick, go back to the whole run on a double-click, and
download the Parquet file of every tick.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from typing import Any
from urllib.parse import parse_qs, urlparse

import pyarrow.parquet as pq
import pytest

import long_runs
from app.storage.db import make_engine, make_session_factory
from conftest import ServerProcess, start_server
from test_dashboard import SERVER_ENV, Tab

pytestmark = pytest.mark.browser

N_TICKS = 600_000


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[ServerProcess, int]]:
    data = tmp_path_factory.mktemp("dash-long") / "data"
    srv = start_server(data, {**SERVER_ENV, "FIBRIL_VISER_ENABLED": "false"})
    try:
        engine = make_engine(f"sqlite:///{data / 'fibril.sqlite'}")
        try:
            run_id, _, _ = long_runs.store(make_session_factory(engine), N_TICKS)
        finally:
            engine.dispose()
        yield srv, run_id
    finally:
        srv.stop()


def _drag(page: Any, box_id: str, a: float, b: float) -> None:
    """Drag across the force chart's plot from fraction a to fraction b of its width."""
    over = page.locator(f"#{box_id} .u-over")
    box = over.bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + a * box["width"], y)
    page.mouse.down()
    page.mouse.move(box["x"] + (a + b) / 2 * box["width"], y, steps=3)
    page.mouse.move(box["x"] + b * box["width"], y, steps=3)
    page.mouse.up()


def _status(page: Any) -> dict[str, str]:
    return page.eval_on_selector("#run-data-status", "e => ({...e.dataset})")  # type: ignore[no-any-return]


def test_a_long_runs_page_opens_decimated_and_zooms_to_every_tick(browser: Any, console: tuple[ServerProcess, int]) -> None:
    srv, run_id = console
    context = browser.new_context(viewport={"width": 1366, "height": 900}, accept_downloads=True)
    try:
        tab = Tab(context, srv.url)
        page = tab.page
        asked: list[dict[str, list[str]]] = []
        page.on("request", lambda r: asked.append(parse_qs(urlparse(r.url).query))
                if re.search(rf"/api/runs/{run_id}/data\b", r.url) else None)
        tab.open(f"#/runs/{run_id}")
        page.wait_for_selector(f'#run-data-status[data-n="{N_TICKS}"]')
        st = _status(page)
        assert st["decimated"] == "true" and int(st["points"]) <= 2000
        assert page.get_attribute("#run-chart-force", "data-points") == st["points"]
        assert asked[0]["max_points"] == ["2000"] and "t0_s" not in asked[0], "the whole run, decimated"
        assert not any("max_points" not in q for q in asked), "no request for every tick of a 600 000-tick run"

        # Each drag over the middle tenth of the chart zooms about tenfold; the page asks for that window.
        widths = [float(st["t1"]) - float(st["t0"])]
        for _ in range(6):
            before = len(asked)
            _drag(page, "run-chart-force", 0.45, 0.55)
            page.wait_for_function(f"document.querySelector('#run-data-status').dataset.t1 - "
                                   f"document.querySelector('#run-data-status').dataset.t0 < {widths[-1] * 0.5}")
            st = _status(page)
            widths.append(float(st["t1"]) - float(st["t0"]))
            assert "t0_s" in asked[-1] and len(asked) > before
            assert page.get_attribute("#run-chart-force", "data-points") == st["points"]
            if st["decimated"] == "false":
                break
        assert st["decimated"] == "false", f"still decimated after zooming to {widths}"
        # Every tick of the window: as many points as ticks, and the ticks lie in the window.
        t0, t1 = float(st["t0"]), float(st["t1"])
        ticks = int(st["n"])
        assert int(st["points"]) == ticks > 0
        assert abs(ticks - ((t1 - t0) / long_runs.PERIOD_S)) <= 1.5
        page.screenshot(path=str(srv.data_dir / "long-run-zoomed.png"))

        # A double-click brings the whole run back.
        page.dblclick("#run-chart-force .u-over")
        page.wait_for_selector(f'#run-data-status[data-n="{N_TICKS}"]')
        assert _status(page)["decimated"] == "true"

        # The Parquet download is every tick, with the run's metadata.
        with page.expect_download() as dl:
            page.click("#download-parquet")
        path = dl.value.path()
        table = pq.read_table(path, columns=["seq", "f_uN"])
        assert table.num_rows == N_TICKS and table.column("seq").to_pylist()[-1] == N_TICKS - 1
        assert max(table.column("f_uN").to_pylist()) == pytest.approx(long_runs.SPIKE_N * 1e6, rel=1e-12)
        assert json.loads(pq.read_schema(path).metadata[b"fibril"])["run"]["id"] == run_id
        assert tab.errors == []
    finally:
        context.close()
