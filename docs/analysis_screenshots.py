"""Screenshots of the analysis the console draws: a DMA sweep and a creep run on the realistic twin.

Starts `fibril serve` on the realistic twin (127.0.0.1, free ports, a temporary data directory),
registers two samples, runs a DMA frequency sweep and a creep run with recovery, prints the
analysis next to the twin's closed forms, and saves 1366×768 screenshots of the two run pages
(scrolled to their analysis) and of the Results page, taken in Debian's Chromium:

    .venv/bin/python docs/analysis_screenshots.py --out-dir docs

The twin runs in real time: the defaults take about three minutes.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._serve import serve  # noqa: E402

from hardware.sim.fibril_analytic import creep_compliance_per_pa, storage_loss_moduli_pa  # noqa: E402
from hardware.sim.fibril_plant import RealisticFibrilParams  # noqa: E402

CHROMIUM = "/usr/bin/chromium"


def _serve(data_dir: Path) -> tuple[subprocess.Popen[bytes], str]:
    return serve(data_dir, {"FIBRIL_TWIN_MODEL": "realistic", "FIBRIL_WATCHDOG_S": "5"}, data_dir / "server.log")


def _run(c: httpx.Client, body: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    r = c.post("/api/runs", json=body)
    r.raise_for_status()
    run_id = r.json()["id"]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run: dict[str, Any] = c.get(f"/api/runs/{run_id}").json()
        if run["status"] not in ("pending", "running"):
            if run["status"] != "completed":
                raise SystemExit(f"run {run_id} {run['status']}: {run['failure_reason']}")
            return run
        time.sleep(0.5)
    raise SystemExit(f"run {run_id} did not end within {timeout_s} s")


def _shoot(browser: Any, url: str, path: Path, ready: str) -> None:
    """Screenshot the page at `url` with its analysis card (or first card) at the top of a 1366×768 view."""
    page = browser.new_page(viewport={"width": 1366, "height": 768})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_selector(ready)
    page.wait_for_timeout(800)  # charts size themselves on the next frames
    page.evaluate("""() => {
        const a = document.querySelector('#analysis');
        if (a) window.scrollTo(0, a.getBoundingClientRect().top + window.scrollY - 56);
    }""")
    page.wait_for_timeout(300)
    page.screenshot(path=str(path))
    page.close()
    from PIL import Image  # matplotlib's dependency; 256 colours keep a screenshot near 50 kB

    Image.open(path).convert("RGB").quantize(256).save(path, optimize=True)
    if errors:
        raise SystemExit(f"{url}: the page logged errors: {errors}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", type=Path, default=ROOT / "docs")
    ap.add_argument("--frequencies", type=float, nargs="+", default=[0.2, 0.5, 1.0, 2.0, 5.0, 10.0], help="DMA frequencies [Hz]")
    ap.add_argument("--cycles", type=int, default=8, help="cycles per frequency")
    ap.add_argument("--hold-s", type=float, default=60.0, help="creep hold [s]")
    ap.add_argument("--recovery-s", type=float, default=20.0, help="creep recovery [s]")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    args.out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = _serve(Path(tmp))
        try:
            with httpx.Client(base_url=url, timeout=10) as c:
                mouse = c.post("/api/samples", json={"label": "M-1", "species": "mouse", "tissue": "tail tendon",
                                                    "diameter_nm": 300, "length_um": 50}).json()["id"]
                rat = c.post("/api/samples", json={"label": "R-1", "species": "rat", "tissue": "tail tendon",
                                                  "diameter_nm": 150, "length_um": 50}).json()["id"]
                dma = _run(c, {"sample_id": mouse, "protocol": {
                    "kind": "dma", "mean_uN": 2.5, "amplitude_uN": 0.4, "frequencies_hz": args.frequencies,
                    "cycles": args.cycles, "preload_s": 2.0}}, timeout_s=600)
                creep = _run(c, {"sample_id": rat, "protocol": {
                    "kind": "creep", "preload_uN": 0.2, "preload_s": 10.0, "hold_uN": 0.8, "ramp_s": 0.05,
                    "hold_s": args.hold_s, "recovery_s": args.recovery_s}}, timeout_s=600)
                # A second DMA sample for the Results page: the rat fibril at the same stress.
                _run(c, {"sample_id": rat, "protocol": {
                    "kind": "dma", "mean_uN": 0.625, "amplitude_uN": 0.1, "frequencies_hz": args.frequencies,
                    "cycles": args.cycles, "preload_s": 2.0}}, timeout_s=600)
            fib = RealisticFibrilParams()
            print(f"DMA run {dma['id']} (M-1, 300 nm, 50 µm, 2.5 ± 0.4 µN):")
            print("   f [Hz]   E′ [MPa] (model)   E″ [MPa] (model)   tan δ")
            for p in dma["results"]["analysis"]["points"]:
                e1, e2 = storage_loss_moduli_pa(fib, p["frequency_hz"])
                print(f"  {p['frequency_hz']:7g}   {p['storage_modulus_pa'] / 1e6:7.1f} ({e1 / 1e6:5.1f})"
                      f"     {p['loss_modulus_pa'] / 1e6:6.2f} ({e2 / 1e6:5.2f})     {p['tan_delta']:.4f}")
            a = creep["results"]["analysis"]
            print(f"creep run {creep['id']} (R-1, 150 nm, 50 µm, 0.2 → 0.8 µN, σ0 {a['stress_pa'] / 1e6:.1f} MPa):")
            for t, j in a["compliance_at"].items():
                model = float(creep_compliance_per_pa(fib, [float(t)])[0])
                print(f"  J({t} s) = {j * 1e6:.5f} 1/MPa (twin's linear J(t): {model * 1e6:.5f})")
            for m in ("sls", "burgers", "prony"):
                print(f"  {m}: R² {a[m]['r2']:.5f}  {a[m]['parameters']}")
            if a.get("recovery"):
                print(f"  recovery: {a['recovery']}")
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--headless", "--no-sandbox", "--disable-gpu"])
                try:
                    _shoot(browser, f"{url}/#/runs/{dma['id']}", args.out_dir / "analysis-dma.png", "#analysis-loop-0 canvas")
                    _shoot(browser, f"{url}/#/runs/{creep['id']}", args.out_dir / "analysis-creep.png", "#analysis-creep-chart canvas")
                    _shoot(browser, f"{url}/#/results?kind=dma", args.out_dir / "analysis-results.png", "#results-dma-chart canvas")
                finally:
                    browser.close()
            print(f"screenshots in {args.out_dir}: analysis-dma.png, analysis-creep.png, analysis-results.png")
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()


if __name__ == "__main__":
    main()
