"""The analysis in the browser (real Chromium through Playwright) against a console on the realistic twin.

A short DMA sweep started from the live view with the nominal model filled from the sample, a
short creep run with recovery and a step run: their pages draw the analysis and its tables match
the API; the creep fits drawn in the browser are the fitted models; the Results page lists the
runs, filters them and downloads their CSV; an analysis error is shown as such.
"""

from __future__ import annotations

import csv
import io
import math
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.analysis.creep import burgers_compliance, prony_compliance, sls_compliance
from conftest import ServerProcess, start_server, wait_status
from test_dashboard import ARTIFACTS, SERVER_ENV, Tab

pytestmark = pytest.mark.browser

DMA = {"mean_uN": 2.5, "amplitude_uN": 0.4, "frequencies_hz": [2.0, 5.0], "cycles": 8, "preload_s": 1.0}
CREEP = {"kind": "creep", "preload_uN": 0.2, "preload_s": 1.0, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 4.0, "recovery_s": 2.0}
STEP = {"kind": "step", "preload_uN": 0.5, "step_uN": 0.5, "step_at_s": 1.0, "duration_s": 2.5}


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = start_server(tmp_path_factory.mktemp("dash-analysis") / "data", {**SERVER_ENV, "FIBRIL_TWIN_MODEL": "realistic"})
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def api(console: ServerProcess) -> Iterator[httpx.Client]:
    with console.client() as c:
        yield c


@pytest.fixture
def tabs(browser: Any, console: ServerProcess) -> Iterator[Any]:
    """Tabs in one 1366×768 browser context; at the end, no tab may have logged an error."""
    context = browser.new_context(viewport={"width": 1366, "height": 768}, accept_downloads=True)
    opened: list[Tab] = []

    def new_tab() -> Tab:
        t = Tab(context, console.url)
        opened.append(t)
        return t

    try:
        yield new_tab
        errors = [e for t in opened for e in t.errors]
        assert errors == [], "the dashboard logged errors"
    finally:
        context.close()


def _sample(api: httpx.Client, label: str, species: str, diameter_nm: float) -> int:
    r = api.post("/api/samples", json={"label": label, "species": species, "tissue": "tail tendon",
                                       "diameter_nm": diameter_nm, "length_um": 50})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


@pytest.fixture(scope="module")
def samples(api: httpx.Client) -> dict[str, int]:
    return {"mouse": _sample(api, "M-1", "mouse", 300), "rat": _sample(api, "R-1", "rat", 150),
            "step": _sample(api, "S-1", "mouse", 200)}


@pytest.fixture(scope="module")
def creep_run(api: httpx.Client, samples: dict[str, int]) -> dict[str, Any]:
    r = api.post("/api/runs", json={"sample_id": samples["rat"], "protocol": CREEP})
    assert r.status_code == 201, r.text
    run = wait_status(api, r.json()["id"], {"completed", "aborted", "failed"}, timeout=60)
    assert run["status"] == "completed", run["failure_reason"]
    return run


def _shown(text: str) -> float:
    """The number a cell shows ("285.4 MPa" → 285.4)."""
    return float(text.strip().split()[0])


def _sig4(v: float) -> float:
    """A value as the page shows it: 4 significant digits."""
    return float(format(v, ".4g"))


def _wait_idle(api: httpx.Client, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while api.get("/api/rig").json()["rig"]["state"] != "idle":
        assert time.monotonic() < deadline, "the rig did not become idle"
        time.sleep(0.05)


def test_dma_from_the_live_view_with_the_sample_nominal_and_its_run_page(tabs: Any, api: httpx.Client,
                                                                         samples: dict[str, int]) -> None:
    """Start a 2-frequency DMA sweep with the nominal model from the sample; its page shows moduli, tan δ, loops and a table that match the API."""
    _wait_idle(api)
    tab = tabs()
    page = tab.open("#/live")
    page.wait_for_selector("#nominal-from-sample")
    page.wait_for_function("document.querySelectorAll('#sample-select option').length > 3")
    page.select_option("#sample-select", str(samples["mouse"]))
    page.select_option("#protocol-kind", "dma")
    page.fill("#p-dma-mean_uN", str(DMA["mean_uN"]))
    page.fill("#p-dma-amplitude_uN", str(DMA["amplitude_uN"]))
    page.fill("#p-dma-frequencies_hz", "2, 5")
    page.fill("#p-dma-cycles", str(DMA["cycles"]))
    page.fill("#p-dma-preload_s", str(DMA["preload_s"]))

    # The nominal model from the sample at an E the operator chose.
    assert page.input_value("#nominal-modulus") == "300"
    page.fill("#nominal-modulus", "250")
    page.click("#nominal-from-sample")
    page.wait_for_function("document.querySelector('#nominal-note').textContent.includes('K_f')")
    nominal = api.get(f"/api/samples/{samples['mouse']}/nominal", params={"modulus_MPa": 250}).json()
    kf = 250e6 * math.pi * (300e-9) ** 2 / 4 / 50e-6  # E·A/L0
    assert nominal["kf_n_per_m"] == pytest.approx(kf, rel=1e-12)
    for key in ("kc_n_per_m", "kf_n_per_m", "df_ns_per_m", "mf_kg"):
        assert float(page.input_value(f"#ctrl-nominal-{key}")) == pytest.approx(nominal[key], rel=1e-5)
    assert "0.3534 N/m" in page.text_content("#nominal-note")
    # auto identifies its own nominal (and takes its prior from the geometry): the form's nominal is
    # stored as given with a controller that keeps it, FB only (which admission never refuses).
    page.select_option("#ctrl-kind", "fb")

    page.wait_for_selector("#conn-badge[data-state=ok]")
    page.click("#start-btn")
    page.wait_for_selector("#live-status[data-state=running]")
    page.wait_for_selector("#live-status[data-state=completed]", timeout=60_000)
    run_id = int(page.get_attribute("#live-run", "data-run-id") or 0)
    run = api.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "completed" and run["kind"] == "dma"
    assert run["controller"]["nominal"]["kf_n_per_m"] == pytest.approx(kf, rel=1e-5)
    a = run["results"]["analysis"]
    assert not a.get("error") and [p["frequency_hz"] for p in a["points"]] == DMA["frequencies_hz"]

    page.goto(f"{tab.base}/#/runs/{run_id}")
    page.wait_for_selector("#analysis[data-state=ok]")
    for chart in ("#analysis-dma-moduli", "#analysis-dma-tan", "#analysis-loop-0", "#analysis-loop-1"):
        page.wait_for_selector(f"{chart} canvas")
    assert page.get_attribute("#analysis-dma-moduli", "data-points") == "2"
    rows = page.locator("#analysis-dma-table tbody tr")
    assert rows.count() == 2
    for i, p in enumerate(a["points"]):
        row = rows.nth(i)

        def cell(key: str, row: Any = row) -> str:
            return str(row.locator(f'[data-key="{key}"]').text_content())

        assert _shown(cell("frequency")) == p["frequency_hz"] and cell("frequency").endswith("Hz")
        assert _shown(cell("storage")) == _sig4(p["storage_modulus_pa"] / 1e6) and cell("storage").endswith("MPa")
        assert _shown(cell("loss")) == _sig4(p["loss_modulus_pa"] / 1e6)
        assert _shown(cell("tan_delta")) == _sig4(p["tan_delta"])
        assert _shown(cell("strain_amplitude")) == _sig4(p["strain_amplitude"] * 100) and cell("strain_amplitude").endswith("%")
        assert cell("cycles") == f"{p['cycles_analysed']} of {DMA['cycles']}"
        # The loop draws the ticks of the fitted window: as many as the analysis fitted.
        assert page.get_attribute(f"#analysis-loop-{i}", "data-points") == str(p["n_samples"])
    # E′ of the twin's fibril rises with frequency (viscoelastic stiffening), and the page's order is the API's.
    assert a["points"][1]["storage_modulus_pa"] > a["points"][0]["storage_modulus_pa"]
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-dma-run.png"))

    # Re-analyse: the server redoes it, the page redraws and the run records it.
    page.click("#reanalyse-btn")
    page.wait_for_function("document.querySelector('#analysis-status').textContent.startsWith('re-analysed')")
    page.wait_for_selector("#analysis-loop-1 canvas")
    assert page.locator("#analysis-dma-table tbody tr").count() == 2
    events = [e["kind"] for e in api.get(f"/api/runs/{run_id}").json()["events"]]
    assert events.count("analyzed") == 1


def test_creep_page_draws_the_fitted_models_and_tables(tabs: Any, api: httpx.Client, creep_run: dict[str, Any]) -> None:
    """J(t) with the SLS, Burgers and Prony fits on a log time axis; the fits drawn are the fitted models; tables match."""
    a = creep_run["results"]["analysis"]
    assert not a.get("error"), a
    tab = tabs()
    page = tab.open(f"#/runs/{creep_run['id']}")
    page.wait_for_selector("#analysis[data-state=ok]")
    page.wait_for_selector("#analysis-creep-chart canvas")
    legend = page.text_content("#analysis-creep-chart .u-legend") or ""
    for name in ("J(t), log-bin means [1/MPa]", "SLS fit [1/MPa]", "Burgers fit [1/MPa]", "Prony fit [1/MPa]"):
        assert name in legend
    # The chart's x axis holds the resampled data's times and the fits' 200-point log grid.
    n_x = int(page.get_attribute("#analysis-creep-chart", "data-points") or 0)
    assert len(a["resampled_t_s"]) <= n_x <= len(a["resampled_t_s"]) + 200

    # Compliance at decade times and J0, in 1/MPa.
    assert "1" in a["compliance_at"]  # a 4 s hold fitted from about 0.5 s covers 1 s
    assert page.locator('#analysis-creep-summary [data-key^="compliance_"]').count() == len(a["compliance_at"])
    for t, j in a["compliance_at"].items():
        text = page.text_content(f'#analysis-creep-summary [data-key="compliance_{t}s"]') or ""
        assert text.endswith("1/MPa") and _shown(text) == _sig4(j * 1e6)
    assert _shown(page.text_content('#analysis-creep-summary [data-key="stress"]') or "") == _sig4(a["stress_pa"] / 1e6)
    rec = page.text_content('#analysis-creep-summary [data-key="permanent"]') or ""
    assert _shown(rec) == _sig4(a["recovery"]["permanent_strain"] * 100) and rec.endswith("%")
    for model in ("sls", "burgers", "prony"):
        assert _shown(page.text_content(f'#analysis-fits [data-key="{model}_r2"]') or "") == float(format(a[model]["r2"], ".5g"))

    # The page evaluates the models from the stored parameters: the same J(t) as the analysis's own functions,
    # and the R² of those curves on the resampled data is the stored one.
    t = [float(v) for v in np.geomspace(0.05, 20.0, 9)]
    js = page.evaluate(
        """async ([t, a]) => {
            const m = await import('/js/analysis.js');
            const r2 = {};
            for (const k of ['sls', 'burgers', 'prony']) r2[k] = m.rSquared(a.resampled_compliance_per_pa, m.fitCompliance(k, a[k], a.resampled_t_s));
            return { sls: m.fitCompliance('sls', a.sls, t), burgers: m.fitCompliance('burgers', a.burgers, t),
                     prony: m.fitCompliance('prony', a.prony, t), r2 };
        }""", [t, a])
    sls, bur, pr = a["sls"]["parameters"], a["burgers"]["parameters"], a["prony"]
    inv = (lambda v: 0.0 if v is None else 1.0 / v)
    expected = {
        "sls": sls_compliance(t, inv(sls["e1_pa"]), inv(sls["e2_pa"]), sls["tau_s"]),
        "burgers": burgers_compliance(t, inv(bur["e1_pa"]), inv(bur["eta1_pa_s"]), inv(bur["e2_pa"]), bur["tau2_s"]),
        "prony": prony_compliance(t, pr["j0_per_pa"], tuple(pr["compliance_per_pa"]), tuple(pr["tau_s"]), pr["flow_viscosity_pa_s"]),
    }
    for model, want in expected.items():
        assert js[model] == pytest.approx(list(want), rel=1e-9), model
        assert js["r2"][model] == pytest.approx(a[model]["r2"], abs=1e-9), model
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-creep-run.png"))


def test_step_metrics_strain_response_and_an_analysis_error(tabs: Any, api: httpx.Client, samples: dict[str, int]) -> None:
    """A step run shows its metrics and strain response; a run too short to analyse says why instead of plots."""
    _wait_idle(api)
    r = api.post("/api/runs", json={"sample_id": samples["step"], "protocol": STEP})
    assert r.status_code == 201, r.text
    run = wait_status(api, r.json()["id"], {"completed", "aborted", "failed"}, timeout=60)
    assert run["status"] == "completed", run["failure_reason"]
    a = run["results"]["analysis"]
    tab = tabs()
    page = tab.open(f"#/runs/{run['id']}")
    page.wait_for_selector("#analysis[data-state=ok]")
    page.wait_for_selector("#analysis-step-strain canvas")
    assert page.get_attribute("#analysis-step-strain", "data-points") == str(run["stored_ticks"])
    rise = page.text_content('#analysis-step-metrics [data-key="rise"]') or ""
    assert rise.endswith("ms") and _shown(rise) == _sig4(a["metrics"]["rise_time_s"] * 1e3)
    # Overshoot and settling of the raw force against the command, then the smoothed ones with their window.
    m = a["metrics"]
    over = page.text_content('#analysis-step-metrics [data-key="overshoot"]') or ""
    assert _shown(over) == _sig4(m["overshoot_n"] * 1e6)
    settle_row = page.locator('#analysis-step-metrics tr', has=page.locator('[data-key="settling"]'))
    assert (settle_row.locator("th").text_content() or "") == f"settling (band ± {float(format(m['settling_band_n'] * 1e9, '.3g')):g} nN)"
    settle = page.text_content('#analysis-step-metrics [data-key="settling"]') or ""
    assert settle == "never" if m["settling_time_s"] is None else _shown(settle) == _sig4(m["settling_time_s"] * 1e3)
    smoothed_row = page.locator('#analysis-step-metrics tr', has=page.locator('[data-key="overshoot_smoothed"]'))
    assert (smoothed_row.locator("th").text_content() or "") == "overshoot (smoothed, 11 ms avg)"
    assert _shown(page.text_content('#analysis-step-metrics [data-key="overshoot_smoothed"]') or "") == _sig4(m["smoothed"]["overshoot_n"] * 1e6)
    secant = page.text_content('#analysis-step-strain-table [data-key="secant"]') or ""
    assert secant.endswith("MPa") and _shown(secant) == _sig4(a["secant_modulus_pa"] / 1e6)
    assert _shown(page.text_content('#analysis-step-strain-table [data-key="strain_step"]') or "") == _sig4(a["strain_step"] * 100)

    # Aborted before its step: the analysis has an error, and the page shows it rather than plots.
    _wait_idle(api)
    r = api.post("/api/runs", json={"sample_id": samples["step"], "protocol": {**STEP, "duration_s": 30.0, "step_at_s": 20.0}})
    assert r.status_code == 201, r.text
    wait_status(api, r.json()["id"], {"running"})
    api.post(f"/api/runs/{r.json()['id']}/abort")
    aborted = wait_status(api, r.json()["id"], {"aborted"})
    error = aborted["results"]["analysis"]["error"]
    assert error
    page.goto(f"{tab.base}/#/runs/{aborted['id']}")
    page.wait_for_selector("#analysis[data-state=error]")
    assert page.text_content("#analysis-error") == f"No analysis: {error}"
    assert page.locator("#analysis canvas").count() == 0


def test_results_page_lists_filters_plots_and_downloads(tabs: Any, api: httpx.Client, samples: dict[str, int],
                                                        creep_run: dict[str, Any]) -> None:
    """The Results page shows /api/results as a table per kind, filters by sample fields, plots E′(f) per sample and downloads the CSV."""
    dma_runs = [r for r in api.get("/api/runs", params={"kind": "dma", "status": "completed"}).json()]
    if not dma_runs:  # this test on its own: one DMA run of its own
        r = api.post("/api/runs", json={"sample_id": samples["mouse"], "protocol": {"kind": "dma", **DMA}})
        assert r.status_code == 201, r.text
        wait_status(api, r.json()["id"], {"completed"}, timeout=60)
    expected = api.get("/api/results", params={"kind": "dma"}).json()
    assert expected["n"] >= 2
    tab = tabs()
    page = tab.open("#/results")
    page.wait_for_selector(f'#results-count[data-n="{expected["n"]}"]')
    body = page.locator("#results-body tr")
    assert body.count() == expected["n"]
    for i, row in enumerate(expected["rows"]):
        tr = body.nth(i)
        assert tr.get_attribute("data-run-id") == str(row["run_id"])
        assert _shown(tr.locator('[data-key="storage_modulus_MPa"]').text_content() or "") == _sig4(row["storage_modulus_MPa"])
        assert _shown(tr.locator('[data-key="tan_delta"]').text_content() or "") == _sig4(row["tan_delta"])
        assert tr.locator('[data-key="species"]').text_content() == "mouse"
    assert "storage modulus [MPa]" in (page.text_content("#results-table thead") or "")
    page.wait_for_selector("#results-dma-chart canvas")
    assert page.get_attribute("#results-dma-chart", "data-series") == "1"  # one sample has DMA runs
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-results.png"))

    # The CSV link downloads the same query as CSV.
    with page.expect_download() as dl:
        page.click("#results-csv")
    got = list(csv.DictReader(io.StringIO(Path(dl.value.path()).read_text())))
    want = list(csv.DictReader(io.StringIO(api.get("/api/results", params={"kind": "dma", "format": "csv"}).text)))
    assert got == want and len(got) == expected["n"]
    assert dl.value.suggested_filename == "dma-results.csv"

    # Filters: no rat DMA runs; the rat's creep run under kind = creep and a diameter range around 150 nm.
    page.fill("#results-species", "rat")
    page.wait_for_selector('#results-count[data-n="0"]')
    assert page.is_hidden("#results-plot")
    page.select_option("#results-kind", "creep")
    page.fill("#results-dmin", "100")
    page.fill("#results-dmax", "200")
    page.wait_for_selector('#results-count[data-n="1"]')
    row = page.locator("#results-body tr").first
    assert row.get_attribute("data-run-id") == str(creep_run["id"])
    creep_row = api.get("/api/results", params={"kind": "creep", "species": "rat"}).json()["rows"][0]
    assert _shown(row.locator('[data-key="compliance_1s_per_MPa"]').text_content() or "") == _sig4(creep_row["compliance_1s_per_MPa"])
    assert "compliance 1s [1/MPa]" in (page.text_content("#results-table thead") or "")
    assert re.search(r"#/results\?.*kind=creep", page.url) and "species=rat" in page.url
    with page.expect_download() as dl:
        page.click("#results-csv")
    got = list(csv.DictReader(io.StringIO(Path(dl.value.path()).read_text())))
    assert [r["run_id"] for r in got] == [str(creep_run["id"])] and got[0]["species"] == "rat"
    # The filters survive a reload (they are in the URL).
    page.reload()
    page.wait_for_selector('#results-count[data-n="1"]')
    assert page.input_value("#results-species") == "rat" and page.input_value("#results-kind") == "creep"


def test_ramp_to_rupture_page_draws_stress_strain_with_its_marks_and_a_ruptured_badge(tabs: Any, api: httpx.Client) -> None:
    """A ramp that breaks its fibril: a `ruptured` badge (not `completed`), the stress–strain curve up to the break
    with the E fit, yield, strength and break marked, and the figures of the API in the tables."""
    _wait_idle(api)
    sid = _sample(api, "T-1", "rat", 120)  # a geometry of its own: the twin mounts a new fibril for it
    ramp = {"kind": "ramp", "start_uN": 0.0, "preload_s": 0.2, "rate_uN_per_s": 1.0, "end_uN": 4.0}
    r = api.post("/api/runs", json={"sample_id": sid, "protocol": ramp})
    assert r.status_code == 201, r.text
    run = wait_status(api, r.json()["id"], {"completed", "aborted", "failed"}, timeout=60)
    assert (run["status"], run["outcome"]) == ("completed", "ruptured"), run["failure_reason"]
    a = run["results"]["analysis"]
    assert not a.get("error") and a["ruptured"] and a["yield_stress_pa"] is not None, a
    tab = tabs()
    page = tab.open(f"#/runs/{run['id']}")
    page.wait_for_selector("#analysis[data-state=ok]")
    assert page.get_attribute("#run-status", "data-state") == "ruptured" and page.text_content("#run-status") == "ruptured"
    assert page.get_attribute("#run-status", "data-status") == "completed"
    page.wait_for_selector("#analysis-ramp-stress-strain canvas")
    # The curve ends at the break tick: every tick up to it, none after (the detector's tick shows the force gone).
    assert page.get_attribute("#analysis-ramp-stress-strain", "data-points") == str(a["rupture"]["break_seq"] + 1)
    series = (page.get_attribute("#analysis-ramp-stress-strain", "data-series") or "").split("|")
    assert series[0] == "measured σ(ε)" and series[1].startswith("E fit")
    assert {"yield (0.2 % offset)", "ultimate strength", "break"} <= set(series)

    def shown(key: str) -> str:
        return page.text_content(f'#analysis-ramp-summary [data-key="{key}"]') or ""

    assert shown("modulus").endswith("MPa") and _shown(shown("modulus")) == _sig4(a["modulus_pa"] / 1e6)
    assert _shown(shown("modulus_r2")) == float(format(a["modulus_r2"], ".5g"))
    assert _shown(shown("yield")) == _sig4(a["yield_stress_pa"] / 1e6)
    assert _shown(shown("uts")) == _sig4(a["ultimate_stress_pa"] / 1e6)
    assert shown("strain_at_break").endswith("%") and _shown(shown("strain_at_break")) == _sig4(a["strain_at_break"] * 100)
    assert shown("toughness").endswith("MJ/m³") and _shown(shown("toughness")) == _sig4(a["toughness_j_per_m3"] / 1e6)
    assert _shown(shown("rupture_force")) == _sig4(a["rupture"]["force_n"] * 1e6)
    # The key results table names the tensile figures too.
    assert "ultimate tensile strength" in (page.text_content("#run-metrics") or "")
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-ramp-run.png"), full_page=True)
