"""The Rig page in real Chromium: the calibration in use with its uncertainties, and a fresh InvOLS from a contact
ramp file becoming the record in use."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from conftest import ServerProcess, start_server
from test_dashboard import ARTIFACTS, Tab

pytestmark = pytest.mark.browser

RIG = "bench rig"
KC = 5.0
SENSITIVITY = 2e-6  # N/V, given: the record implies InvOLS = 2e-6 / 5 = 400 nm/V
TRUE_INVOLS = 420e-9  # m/V, what this mount's ramp shows


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = start_server(tmp_path_factory.mktemp("dash-rig") / "data", {"FIBRIL_RIG_NAME": RIG})
    try:
        yield srv
    finally:
        srv.stop()


def contact_ramp(path: Path) -> None:
    """A ramp from the free lever into contact with a rigid stop at 1 µm: volts rise 1/InvOLS per metre past it."""
    rng = np.random.default_rng(11)
    x = np.linspace(0.0, 2e-6, 400)
    volts = 0.05 + np.where(x > 1e-6, (x - 1e-6) / TRUE_INVOLS, 0.0) + rng.normal(0, 1e-3, x.size)
    path.write_text("x_p_m,volts\n" + "".join(f"{a:.9e},{b:.6f}\n" for a, b in zip(x, volts)))


def test_rig_page_shows_the_calibration_and_a_contact_ramp_makes_a_fresh_invols_the_one_in_use(
        browser: Any, console: ServerProcess, tmp_path: Path) -> None:
    with console.client() as api:
        r = api.post("/api/calibrations?select=true", json={
            "rig_name": RIG, "calibrated_on": "2026-12-01", "kc_n_per_m": KC, "kc_uncertainty_n_per_m": 0.25,
            "kc_method": "thermal tune", "force_sensitivity_n_per_v": SENSITIVITY})
        assert r.status_code == 201, r.text
        first = r.json()
    ramp = tmp_path / "ramp.csv"
    contact_ramp(ramp)
    context = browser.new_context(viewport={"width": 1366, "height": 900})
    try:
        tab = Tab(context, console.url)
        page = tab.open("#/rig")
        page.wait_for_selector("#rig-calibration table")
        text = page.inner_text("#rig-calibration")
        assert f"#{first['id']}" in text and "5 N/m ± 5 %" in text and "none (force sensitivity given directly)" in text
        assert RIG in page.inner_text("#rig-info")
        page.set_input_files("#invols-file", str(ramp))
        page.click("#invols-fit")
        page.wait_for_selector("#invols-result table")
        shown = page.inner_text("#invols-result")
        m = re.search(r"InvOLS\s+([0-9.]+) nm/V ± ([0-9.]+) nm/V", shown)
        assert m is not None, shown
        invols_nm, u_nm = float(m.group(1)), float(m.group(2))
        assert abs(invols_nm - TRUE_INVOLS * 1e9) < max(4 * u_nm, 1.0)
        change = re.search(r"change\s+([-+][0-9.]+) % against 400 nm/V", shown)
        assert change is not None, shown
        assert float(change.group(1)) == pytest.approx((invols_nm - 400.0) / 400.0 * 100, abs=0.05)  # ≈ +5 %
        page.wait_for_selector("#rig-records tr.selected")
        page.screenshot(path=str(ARTIFACTS / "rig-invols.png"), full_page=True)
        assert tab.errors == []
    finally:
        context.close()
    with httpx.Client(base_url=console.url) as api:
        recs = api.get("/api/calibrations", params={"rig_name": RIG}).json()
    in_use = [c for c in recs if c["selected"]]
    assert len(in_use) == 1 and in_use[0]["id"] != first["id"]
    assert in_use[0]["invols_m_per_v"] == pytest.approx(invols_nm * 1e-9, rel=1e-3)
    assert in_use[0]["force_sensitivity_n_per_v"] == pytest.approx(KC * in_use[0]["invols_m_per_v"], rel=1e-9)
    assert [c for c in recs if c["id"] == first["id"]][0]["record"] == first["record"]  # the old record unchanged
