"""Does the live 3D view cost the control loop lateness? Runs on the twin with and without it, side by side.

One console (twin, fresh SQLite in a temporary directory, no HTTP server) runs `--pairs` pairs of
step tests of `--seconds` each; in every pair one run has the viser view drawing at 30 Hz (with a
viser websocket client in another process reading every scene update, as a browser would) and
the other has no view. The order alternates (AB, BA, …) so slow drifts of the machine's load hit
both conditions alike. Lateness is each tick's `late_s` as the loop stored it. Prints, per
condition: ticks, lateness p50/p99/p99.9/max, ticks later than one period, and the runs' status;
then the view's frame rate and what the client received.

    .venv/bin/python benchmarks/view3d_lateness.py --pairs 4 --seconds 4

The watchdog is set to 5 s so that a stall on a loaded machine shows in the figures instead of
ending the run early. Bounded: about pairs × 2 × (seconds + 1.5) s.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.console import Console  # noqa: E402
from app.protocols import StepProtocol  # noqa: E402
from app.runs.manager import read_rows  # noqa: E402
from app.settings import Settings  # noqa: E402
from app.storage.models import Run, Sample  # noqa: E402
from app.loop import COL  # noqa: E402

from controller import ControllerSettings  # noqa: E402


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def viser_client(url: str) -> None:
    """Read a viser server's websocket until SIGTERM; print messages and bytes received as JSON."""
    import msgspec
    import viser
    from websockets.sync.client import connect

    stats = {"frames": 0, "bytes": 0}
    stop = False

    def _term(*_: Any) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _term)
    with connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                 max_size=None, open_timeout=10) as ws:
        # A browser reports its camera first; viser counts it as a client (and the view draws) from then on.
        ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [35.0, -95.0, 50.0], "fov": 1.3,
            "near": 0.5, "far": 5000.0, "image_height": 720, "image_width": 1280, "look_at": [-28.0, 0.0, 26.0],
            "up_direction": [0.0, 0.0, 1.0]}))
        print("connected", flush=True)
        while not stop:
            try:
                msg = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            stats["frames"] += 1
            stats["bytes"] += len(msg)
    print(json.dumps(stats), flush=True)


def _figures(late_s: np.ndarray, period_s: float) -> dict[str, float]:
    return {
        "ticks": int(late_s.size),
        "p50_us": float(np.percentile(late_s, 50) * 1e6),
        "p99_us": float(np.percentile(late_s, 99) * 1e6),
        "p999_us": float(np.percentile(late_s, 99.9) * 1e6),
        "max_us": float(late_s.max() * 1e6),
        "late_ticks": int(np.count_nonzero(late_s > period_s)),
    }


def _one_run(console: Console, sample_id: int, seconds: float) -> tuple[np.ndarray, str]:
    assert console.manager is not None and console.sessions is not None
    proto = StepProtocol(preload_uN=0.0, step_uN=0.5, step_at_s=min(1.0, seconds / 2), duration_s=seconds)
    run_id = console.manager.start(sample_id, proto, None, ControllerSettings())
    if not console.manager.wait_idle(seconds + 30):
        raise RuntimeError(f"run {run_id} did not end")
    with console.sessions() as s:
        run = s.get(Run, run_id)
        assert run is not None
        status = run.status
    rows = read_rows(console.sessions, run_id)
    return rows[:, COL["late_s"]], status


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=4, help="pairs of runs (one with the view, one without)")
    ap.add_argument("--seconds", type=float, default=4.0, help="length of each run [s]")
    ap.add_argument("--no-client", action="store_true", help="start the view but connect no client to it (it then draws nothing)")
    args = ap.parse_args()
    if not (1 <= args.pairs <= 50 and 0.5 <= args.seconds <= 120):
        ap.error("pairs must be 1..50 and seconds 0.5..120")

    with tempfile.TemporaryDirectory(prefix="fibril-view3d-bench-") as tmp:
        settings = Settings(data_dir=Path(tmp), viser_enabled=False, viser_port=_free_port(), watchdog_s=5.0)
        console = Console(settings)
        console.start()
        try:
            assert console.sessions is not None and console.loop is not None
            with console.sessions() as s:
                sample = Sample(label="bench", length_m=20e-6, diameter_m=200e-9)
                s.add(sample)
                s.commit()
                sample_id = sample.id
            period = console.rig.period_s
            late: dict[str, list[np.ndarray]] = {"without view": [], "with view": []}
            status: dict[str, list[str]] = {"without view": [], "with view": []}
            view_stats: list[dict[str, Any]] = []
            client_stats: list[dict[str, Any]] = []
            for pair in range(args.pairs):
                order = ("without view", "with view") if pair % 2 == 0 else ("with view", "without view")
                for cond in order:
                    client = None
                    if cond == "with view":
                        console.view = console.start_view()
                        if not args.no_client:
                            client = subprocess.Popen([sys.executable, __file__, "--viser-client", console.view.url],
                                                      stdout=subprocess.PIPE, text=True)
                            assert client.stdout is not None
                            if client.stdout.readline().strip() != "connected":
                                raise RuntimeError("the viser client did not connect")
                            time.sleep(0.3)  # let it take the initial scene
                    frames0 = console.view.frames if console.view else 0
                    t0 = time.monotonic()
                    lat, st = _one_run(console, sample_id, args.seconds)
                    wall = time.monotonic() - t0
                    late[cond].append(lat)
                    status[cond].append(st)
                    if console.view is not None:
                        view_stats.append({"frames": console.view.frames - frames0, "wall_s": wall})
                        if client is not None:
                            client.send_signal(signal.SIGTERM)
                            out, _ = client.communicate(timeout=10)
                            client_stats.append(json.loads(out.strip().splitlines()[-1]) if out.strip() else {})
                        console.view.stop()
                        console.view = None
            priority = console.loop.priority
        finally:
            console.stop()

    print(f"loop lateness on the twin, {args.pairs} pairs of {args.seconds:g} s step runs "
          f"(period {period * 1e3:g} ms, real-time priority: {priority.get('detail')}, {os.cpu_count()} CPUs)")
    print(f"{'condition':<14}{'ticks':>8}{'p50 µs':>10}{'p99 µs':>10}{'p99.9 µs':>10}{'max µs':>10}{'late ticks':>12}  runs")
    for cond in ("without view", "with view"):
        f = _figures(np.concatenate(late[cond]), period)
        print(f"{cond:<14}{f['ticks']:>8}{f['p50_us']:>10.1f}{f['p99_us']:>10.1f}{f['p999_us']:>10.1f}{f['max_us']:>10.1f}"
              f"{f['late_ticks']:>12}  {', '.join(status[cond])}")
    print("per run, max lateness µs / late ticks:")
    for cond in ("without view", "with view"):
        print(f"  {cond:<14}" + "  ".join(f"{x.max() * 1e6:.0f}/{np.count_nonzero(x > period)}" for x in late[cond]))
    # Paired difference (runs of one pair share the machine's load of that moment).
    diff = np.array([np.count_nonzero(w > period) - np.count_nonzero(wo > period)
                     for w, wo in zip(late["with view"], late["without view"])], dtype=float)
    if diff.size >= 2:
        half = 2 * diff.std(ddof=1) / np.sqrt(diff.size)
        print(f"late ticks per run, with minus without view: {diff.mean():+.1f} ± {half:.1f} (mean ± 2 standard errors, "
              f"{diff.size} pairs)")
    rate = [v["frames"] / v["wall_s"] for v in view_stats if v["wall_s"] > 0]
    print(f"view: {np.mean(rate):.1f} frames/s drawn (limit 30)" if rate else "view: no frames")
    if client_stats:
        msgs = sum(c.get("frames", 0) for c in client_stats)
        kib = sum(c.get("bytes", 0) for c in client_stats) / 1024
        print(f"viser client: {msgs} websocket messages, {kib:.0f} KiB received over {len(client_stats)} runs")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--viser-client":
        viser_client(sys.argv[2])
        sys.exit(0)
    sys.exit(main())
