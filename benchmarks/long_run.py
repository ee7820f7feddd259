"""What a long run costs: an H-hour creep recorded on the twin through the console's own path, beside a 60 s one.

    .venv/bin/python benchmarks/long_run.py --hours 0.5 [--scale 20] [--no-browser]

For each run (the long one and a 60 s one, each on a fresh console with the realistic twin at
FIBRIL_TWIN_TIME_SCALE=scale, so loop → ring → recorder → database → live hub are the console's
own): the peak and end RSS of the console and of its loop process while it records, the database
bytes per tick, the recording's speed, the end-of-run results time (from the last tick, in host time, to the run stored
`completed` with its results), the time to read a random 10 s window (median of 20) and a
whole-run view of 2000 points (median of 5), each export's throughput and the console's peak RSS
above its RSS just before (medians of three), and the time to the run page's first chart in Chromium. It
prints medians and the long run's figures over the short one's.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._serve import serve  # noqa: E402

CHROMIUM = Path("/usr/bin/chromium")


def rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


class Sampler(threading.Thread):
    """Polls the RSS of a set of processes every `every_s`, keeping each one's peak."""

    def __init__(self, pids: dict[str, int], every_s: float = 0.02) -> None:
        super().__init__(daemon=True)
        self.pids = pids
        self.every_s = every_s
        self.peak = {k: 0.0 for k in pids}
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            for k, pid in self.pids.items():
                self.peak[k] = max(self.peak[k], rss_mib(pid))
            self._halt.wait(self.every_s)

    def stop(self) -> dict[str, float]:
        self._halt.set()
        self.join()
        return self.peak


def creep(duration_s: float) -> dict[str, Any]:
    return {"kind": "creep", "preload_uN": 0.2, "preload_s": 1.0, "hold_uN": 1.0, "ramp_s": 0.05,
            "hold_s": max(1.0, duration_s - 1.1), "recovery_s": 0.0}


def measure(seconds: float, scale: float, browser: bool, work: Path) -> dict[str, float]:
    data_dir = work / f"run-{seconds:g}s"
    env = {"FIBRIL_TWIN_TIME_SCALE": str(scale), "FIBRIL_TWIN_MODEL": "realistic", "FIBRIL_VISER_ENABLED": "false",
           "FIBRIL_WATCHDOG_S": "2"}
    proc, url = serve(data_dir, env, work / f"server-{seconds:g}s.log")
    fig: dict[str, float] = {}
    try:
        kids = children(proc.pid)
        loop_pid = kids[0] if kids else proc.pid
        with httpx.Client(base_url=url, timeout=600) as c:
            idle = rss_mib(proc.pid)
            sample = c.post("/api/samples", json={"label": "long", "diameter_nm": 200, "length_um": 50}).json()
            sampler = Sampler({"console": proc.pid, "loop": loop_pid})
            sampler.start()
            started = c.post("/api/runs", json={"sample_id": sample["id"], "protocol": creep(seconds)})
            if started.status_code != 201:
                raise SystemExit(f"the run was refused: {started.text}")
            run = started.json()
            t_start = time.monotonic()
            expected = run["expected_ticks"]
            last_tick_at = None
            while True:
                r = c.get(f"/api/runs/{run['id']}").json()
                if r["status"] in ("completed", "aborted", "failed"):
                    done_at = time.monotonic()
                    break
                prog = c.get("/api/rig").json().get("run")
                if last_tick_at is None and (prog is None and r["status"] == "running" or
                                             prog is not None and prog["elapsed_ticks"] >= expected - 1):
                    last_tick_at = time.monotonic()
                time.sleep(0.05)
            peaks = sampler.stop()
            assert r["status"] == "completed", r.get("failure_reason")
            fig["ticks"] = r["stored_ticks"]
            fig["console_peak_mib"], fig["loop_peak_mib"] = peaks["console"], peaks["loop"]
            fig["console_end_mib"], fig["loop_end_mib"] = rss_mib(proc.pid), rss_mib(loop_pid)
            fig["console_idle_mib"] = idle
            fig["results_s"] = done_at - (last_tick_at or done_at)
            fig["record_wall_s"] = (last_tick_at or done_at) - t_start
            fig["speed_x_real_time"] = r["stored_ticks"] * r["period_s"] / fig["record_wall_s"]
            db = data_dir / "fibril.sqlite"
            size = sum(p.stat().st_size for p in data_dir.glob("fibril.sqlite*"))
            fig["db_bytes_per_tick"] = size / r["stored_ticks"] if db.exists() else float("nan")
            dur = r["stored_ticks"] * r["period_s"]
            rid = r["id"]

            def timed(params: dict[str, Any]) -> float:
                t0 = time.perf_counter()
                resp = c.get(f"/api/runs/{rid}/data", params={"format": "json", **params})
                resp.raise_for_status()
                return time.perf_counter() - t0

            import random
            rnd = random.Random(18)
            fig["window_10s_ms"] = 1e3 * statistics.median(
                timed({"t0_s": (t := rnd.uniform(0, max(0.0, dur - 10))), "t1_s": t + 10, "max_points": 2000})
                for _ in range(20))
            fig["whole_view_ms"] = 1e3 * statistics.median(timed({"max_points": 2000}) for _ in range(5))
            source = c.get(f"/api/runs/{rid}/data", params={"format": "json", "max_points": 2000}).json()["window"]["source"]
            fig["whole_view_from_summary"] = float(source.startswith("summary"))
            for fmt in ("csv", "json", "parquet"):
                rates, peaks_over = [], []
                for _ in range(3):  # the first Parquet export also imports pyarrow: medians of three
                    base = rss_mib(proc.pid)
                    s = Sampler({"console": proc.pid}, 0.01)
                    s.start()
                    t0 = time.perf_counter()
                    n = 0
                    with c.stream("GET", f"/api/runs/{rid}/data", params={"format": fmt}) as resp:
                        for piece in resp.iter_bytes(1 << 20):
                            n += len(piece)
                    rates.append(n / 1e6 / (time.perf_counter() - t0))
                    peaks_over.append(s.stop()["console"] - base)
                fig[f"{fmt}_MB_per_s"] = statistics.median(rates)
                fig[f"{fmt}_MB"] = n / 1e6
                fig[f"{fmt}_peak_over_before_mib"] = statistics.median(peaks_over)
            if browser and CHROMIUM.exists():
                fig["page_first_chart_s"] = first_chart(url, rid)
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except Exception:  # noqa: BLE001
            proc.kill()
    return fig


def first_chart(url: str, run_id: int) -> float:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox", "--headless=new"])
        try:
            times = []
            for _ in range(3):
                page = b.new_page(viewport={"width": 1366, "height": 900})
                t0 = time.perf_counter()
                page.goto(f"{url}/#/runs/{run_id}")
                page.wait_for_selector("#run-chart-force[data-points]:not([data-points='0'])", timeout=120_000)
                times.append(time.perf_counter() - t0)
                page.close()
            return statistics.median(times)
        finally:
            b.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=0.25, help="length of the long creep [h of run time]")
    ap.add_argument("--scale", type=float, default=20.0, help="FIBRIL_TWIN_TIME_SCALE while recording")
    ap.add_argument("--no-browser", action="store_true", help="skip the run page's time to first chart")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="fibril-long-") as tmp:
        work = Path(tmp)
        short = measure(60.0, args.scale, not args.no_browser, work)
        long = measure(args.hours * 3600, args.scale, not args.no_browser, work)
    print(f"host: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; twin at {args.scale:g}× real time")
    print(f"{'figure':32s} {'60 s':>12s} {f'{args.hours:g} h':>12s} {'ratio':>8s}")
    for k in long:
        a, b = short.get(k, float("nan")), long[k]
        ratio = b / a if a else float("nan")
        print(f"{k:32s} {a:12.4g} {b:12.4g} {ratio:8.3g}")


if __name__ == "__main__":
    main()
