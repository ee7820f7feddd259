"""Load benchmark: many dashboard clients and scripted REST calls during a run on the twin (loopback only).

Starts its own `fibril serve` on 127.0.0.1 (or uses `--url`, which must be a loopback address), opens
`--clients` websocket clients, starts a step run of `--duration` seconds and sends `--rate` REST
requests per second (a mix of reads and sample writes) until the run ends. Then prints:

- the loop's own record of the run: lateness p50/p99/max and ticks later than one period (misses);
- REST latency p50/p99/max, achieved rate, errors;
- per websocket client: frames, ticks received, gap markers, whether `seq` was continuous;
- the stored run read back: stored_ticks == expected_ticks and `seq` continuous from 0.

    .venv/bin/python benchmarks/load.py                      # 20 clients, 200 req/s, 60 s
    .venv/bin/python benchmarks/load.py --duration 10 --baseline --json artifacts/load.json

Bounded: the run lasts `--duration` s, the load stops when it ends, the whole script gives up after
`--duration` + 180 s (twice the duration with `--baseline`). Exit status 0 only without errors and without lost ticks.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import multiprocessing as mp
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable
from urllib.parse import urlsplit

import httpx
import numpy as np
import orjson
from websockets.asyncio.client import connect

from _serve import serve

FINISHED = {"completed", "aborted", "failed", "interrupted"}


def _is_loopback(url: str) -> bool:
    host = urlsplit(url).hostname or ""
    return host in ("localhost", "::1") or host.startswith("127.")


def start_server(data_dir: Path, token: str | None, watchdog_s: float | None = None) -> tuple[subprocess.Popen[bytes], str]:
    """A `fibril serve` on a free loopback port; returns the process and its URL once it answers."""
    env = {"FIBRIL_VISER_ENABLED": "false"}
    if token:
        env["FIBRIL_API_TOKEN"] = token
    if watchdog_s is not None:
        env["FIBRIL_WATCHDOG_S"] = str(watchdog_s)
    return serve(data_dir, env, data_dir.parent / "server.log")


@dataclass
class WsStats:
    """What one websocket client saw of the run."""

    frames: int = 0
    tick_frames: int = 0
    ticks: int = 0
    gaps: int = 0
    continuous: bool = True
    next_seq: int = 0
    saw_end: bool = False
    error: str | None = None


@dataclass
class RestStats:
    """Latencies [s] and failures of the REST load."""

    latencies: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    by_kind: dict[str, int] = field(default_factory=dict)
    lat_by_kind: dict[str, list[float]] = field(default_factory=dict)
    saturated: int = 0


async def ws_client(url: str, headers: dict[str, str], run_id: Callable[[], int], done: Callable[[], bool],
                    stats: WsStats, ready: Callable[[], None]) -> None:
    """Read every frame until the run ends; check the run's `seq` is continuous."""
    try:
        async with connect(url, max_size=None, open_timeout=20, ping_timeout=60, additional_headers=headers) as ws:
            ready()
            give_up: float | None = None  # the client reads until its run's end event, at most 30 s past the run
            while give_up is None or time.monotonic() < give_up:
                if give_up is None and done():
                    give_up = time.monotonic() + 30
                try:
                    raw = await asyncio.wait_for(ws.recv(), 1.0)
                except asyncio.TimeoutError:
                    continue
                stats.frames += 1
                msg = orjson.loads(raw)
                rid = run_id()
                if not rid:
                    continue
                if msg.get("type") == "ticks" and msg.get("run_id") == rid:
                    stats.tick_frames += 1
                    if msg["seq0"] != stats.next_seq:
                        stats.continuous = False
                    stats.next_seq = msg["seq0"] + msg["n"]
                    stats.ticks += msg["n"]
                elif msg.get("type") == "gap" and msg.get("run_id") == rid:
                    stats.gaps += 1
                elif msg.get("type") == "run" and msg.get("run_id") == rid and msg.get("event") in FINISHED:
                    stats.saw_end = True
                    return
    except Exception as exc:  # noqa: BLE001 — reported, not raised
        stats.error = f"{type(exc).__name__}: {exc}"
        ready()


def ws_process(url: str, headers: dict[str, str], n: int, run_id: Any, done: Any, ready: Any, out: Any) -> None:
    """`n` websocket clients in a process of their own (their own GIL), so the REST load cannot starve them."""
    stats = [WsStats() for _ in range(n)]
    opened = 0

    def one_ready() -> None:
        nonlocal opened
        opened += 1
        if opened == n:
            ready.set()

    async def all_clients() -> None:
        await asyncio.gather(*[ws_client(url, headers, lambda: int(run_id.value), done.is_set, st, one_ready)
                               for st in stats])

    asyncio.run(all_clients())
    out.put([dataclasses.asdict(st) for st in stats])


async def rest_load(client: httpx.AsyncClient, rate: float, run_id: int, sample_ids: list[int], done: asyncio.Event,
                    stats: RestStats, max_in_flight: int = 64) -> float:
    """Open-loop REST load at `rate` requests/s until `done`; returns the elapsed time [s]."""
    rng = random.Random(1)
    in_flight: set[asyncio.Task[None]] = set()
    counter = 0

    async def one(kind: str) -> None:
        t0 = time.perf_counter()
        try:
            if kind == "rig":
                r = await client.get("/api/rig")
            elif kind == "run":
                r = await client.get(f"/api/runs/{run_id}")
            elif kind == "runs":
                r = await client.get("/api/runs", params={"limit": 10})
            elif kind == "samples":
                r = await client.get("/api/samples", params={"label": "load", "limit": 50})
            elif kind == "sample":
                r = await client.get(f"/api/samples/{rng.choice(sample_ids)}")
            elif kind == "health":
                r = await client.get("/api/health")
            else:  # a write: register a sample
                nonlocal counter
                counter += 1
                r = await client.post("/api/samples", json={"label": f"load-{run_id}-{counter}-{rng.random():.6f}",
                                                            "length_um": 50.0, "diameter_nm": 200.0})
            stats.latencies.append(time.perf_counter() - t0)
            stats.lat_by_kind.setdefault(kind, []).append(stats.latencies[-1])
            if r.status_code >= 400:
                stats.errors.append(f"{kind}: HTTP {r.status_code} {r.text[:200]}")
        except Exception as exc:  # noqa: BLE001
            stats.errors.append(f"{kind}: {type(exc).__name__}: {exc}")
        stats.by_kind[kind] = stats.by_kind.get(kind, 0) + 1

    kinds = ["rig"] * 4 + ["run"] * 2 + ["runs", "samples", "sample", "health", "write"]
    t0 = time.perf_counter()
    k = 0
    while not done.is_set():
        k += 1
        delay = t0 + k / rate - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        if len(in_flight) >= max_in_flight:
            stats.saturated += 1
            continue
        task = asyncio.create_task(one(rng.choice(kinds)))
        in_flight.add(task)
        task.add_done_callback(in_flight.discard)
    elapsed = time.perf_counter() - t0
    if in_flight:
        await asyncio.wait(in_flight, timeout=15)
    return elapsed


async def one_run(url: str, token: str | None, duration_s: float, n_clients: int, rate: float) -> dict[str, Any]:
    """One step run under load (rate 0 and 0 clients: a quiet baseline); returns the figures."""
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    ws_url = url.replace("http://", "ws://") + "/ws/live"
    # Idle connections are dropped before uvicorn's 5 s keep-alive ends, so a request never races its close.
    limits = httpx.Limits(max_connections=32, max_keepalive_connections=32, keepalive_expiry=2.0)
    async with httpx.AsyncClient(base_url=url, headers=headers, timeout=20, limits=limits) as client:
        await _rearm_if_needed(client)
        samples = []
        for i in range(5):
            r = await client.post("/api/samples", json={"label": f"load-base-{time.time_ns()}-{i}", "length_um": 50.0,
                                                        "diameter_nm": 200.0})
            r.raise_for_status()
            samples.append(r.json()["id"])
        done = asyncio.Event()
        ctx = mp.get_context("spawn")
        shared_run_id, ws_done, ws_ready, ws_out = ctx.Value("q", 0), ctx.Event(), ctx.Event(), ctx.Queue()
        ws_proc = None
        if n_clients:
            ws_proc = ctx.Process(target=ws_process, args=(ws_url, headers, n_clients, shared_run_id, ws_done, ws_ready, ws_out))
            ws_proc.start()
            if not await asyncio.to_thread(ws_ready.wait, 60):
                raise RuntimeError("the websocket clients did not connect within 60 s")

        protocol = {"kind": "step", "preload_uN": 0.2, "step_uN": 0.5, "step_at_s": min(2.0, duration_s / 2),
                    "duration_s": duration_s}
        r = await client.post("/api/runs", json={"sample_id": samples[0], "protocol": protocol})
        r.raise_for_status()
        run = r.json()
        shared_run_id.value = run["id"]

        rest = RestStats()
        load = asyncio.create_task(rest_load(client, rate, run["id"], samples, done, rest)) if rate > 0 else None
        deadline = time.monotonic() + duration_s + 60
        while True:
            run = (await client.get(f"/api/runs/{run['id']}")).json()
            if run["status"] in FINISHED or time.monotonic() > deadline:
                break
            await asyncio.sleep(0.25)
        done.set()
        ws_done.set()
        elapsed = await load if load else 0.0
        ws_stats: list[WsStats] = []
        if ws_proc is not None:
            ws_stats = [WsStats(**d) for d in await asyncio.to_thread(ws_out.get, True, 60)]
            await asyncio.to_thread(ws_proc.join, 10)

        data = (await client.get(f"/api/runs/{run['id']}/data", params={"format": "json"})).json()
        seq = np.asarray(data["data"]["seq"], dtype=np.int64)
    lat = np.asarray(rest.latencies) if rest.latencies else np.zeros(1)
    timing = run.get("timing") or {}
    expected = int(run["expected_ticks"])
    return {
        "loadavg_1min": os.getloadavg()[0], "run_id": run["id"], "status": run["status"], "failure_reason": run.get("failure_reason"),
        "clients": n_clients, "rate_requested_per_s": rate, "duration_s": duration_s,
        "loop": {k: timing.get(k) for k in ("ticks", "lateness_p50_s", "lateness_p99_s", "lateness_p999_s",
                                            "lateness_max_s", "ticks_late_over_period")}
                | {"priority": timing.get("priority")},
        "rest": {"requests": len(rest.latencies) + sum(1 for e in rest.errors if "HTTP" not in e),
                 "achieved_per_s": (len(rest.latencies) / elapsed) if elapsed else 0.0,
                 "p50_ms": float(np.percentile(lat, 50) * 1e3), "p99_ms": float(np.percentile(lat, 99) * 1e3),
                 "max_ms": float(lat.max() * 1e3), "errors": len(rest.errors), "first_errors": rest.errors[:5],
                 "skipped_client_saturated": rest.saturated, "by_kind": rest.by_kind,
                 "p50_ms_by_kind": {k: float(np.percentile(v, 50) * 1e3) for k, v in sorted(rest.lat_by_kind.items())}},
        "ws": {"frames_min": min((s.frames for s in ws_stats), default=0),
               "frames_max": max((s.frames for s in ws_stats), default=0),
               "tick_frames_min": min((s.tick_frames for s in ws_stats), default=0),
               "ticks_min": min((s.ticks for s in ws_stats), default=0),
               "ticks_max": max((s.ticks for s in ws_stats), default=0),
               "clients_saw_end": sum(1 for s in ws_stats if s.saw_end),
               "clients_with_gaps": sum(1 for s in ws_stats if s.gaps), "clients_discontinuous": sum(1 for s in ws_stats if not s.continuous),
               "errors": [s.error for s in ws_stats if s.error]},
        # No tick lost: every tick the loop produced for the run is stored, in order (all expected ones if it completed).
        "stored": {"expected_ticks": expected, "loop_ticks": timing.get("ticks"), "stored_ticks": int(run["stored_ticks"]),
                   "exported_ticks": int(seq.size),
                   "seq_continuous": bool(np.array_equal(seq, np.arange(seq.size))),
                   "none_lost": bool(np.array_equal(seq, np.arange(seq.size)) and seq.size == int(run["stored_ticks"])
                                     and (run["status"] != "completed" or seq.size == expected))},
    }


async def _rearm_if_needed(client: httpx.AsyncClient) -> None:
    """A previous run may have left the rig e-stopped or faulted (watchdog): re-arm it and wait until idle."""
    state = (await client.get("/api/rig")).json()["rig"]["state"]
    if state in ("estopped", "fault"):
        (await client.post("/api/rig/rearm")).raise_for_status()
    deadline = time.monotonic() + 10
    while (await client.get("/api/rig")).json()["rig"]["state"] != "idle":
        if time.monotonic() > deadline:
            raise RuntimeError("the rig did not become idle")
        await asyncio.sleep(0.05)


def _print(label: str, r: dict[str, Any]) -> None:
    loop, rest, ws, st = r["loop"], r["rest"], r["ws"], r["stored"]

    def us(v: float | None) -> str:
        return "—" if v is None else f"{v * 1e6:.0f} µs"

    print(f"\n== {label}: machine load average {r['loadavg_1min']:.1f} on {os.cpu_count()} CPUs")
    print(f"== run {r['run_id']} {r['status']} ({r['duration_s']:g} s, {r['clients']} ws clients, "
          f"{r['rate_requested_per_s']:g} req/s requested)" + (f": {r['failure_reason']}" if r["failure_reason"] else ""))
    print(f"loop     lateness p50 {us(loop['lateness_p50_s'])}  p99 {us(loop['lateness_p99_s'])}  "
          f"p99.9 {us(loop['lateness_p999_s'])}  max {us(loop['lateness_max_s'])}  "
          f"misses (later than one period) {loop['ticks_late_over_period']} of {loop['ticks']}  "
          f"real-time priority {(loop['priority'] or {}).get('granted')}")
    if r["rate_requested_per_s"]:
        print(f"rest     {rest['requests']} requests, {rest['achieved_per_s']:.1f}/s achieved, p50 {rest['p50_ms']:.1f} ms  "
              f"p99 {rest['p99_ms']:.1f} ms  max {rest['max_ms']:.1f} ms, errors {rest['errors']}, "
              f"skipped (client saturated) {rest['skipped_client_saturated']}")
        print("         p50 by request: " + ", ".join(f"{k} {v:.0f} ms" for k, v in rest["p50_ms_by_kind"].items()))
        for e in rest["first_errors"]:
            print(f"         error: {e}")
    if r["clients"]:
        print(f"ws       frames per client {ws['frames_min']}–{ws['frames_max']} (tick frames ≥ {ws['tick_frames_min']}), "
              f"ticks per client {ws['ticks_min']}–{ws['ticks_max']}, clients with gaps {ws['clients_with_gaps']}, "
              f"discontinuous {ws['clients_discontinuous']}, saw the run end {ws['clients_saw_end']}, errors {len(ws['errors'])}")
    print(f"stored   expected {st['expected_ticks']}, loop produced {st['loop_ticks']}, stored {st['stored_ticks']}, "
          f"exported {st['exported_ticks']}, seq continuous {st['seq_continuous']}, none lost {st['none_lost']}")


def _too_long(*_: object) -> None:
    raise TimeoutError("the benchmark took too long")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="length of the run under load [s] (default 60)")
    p.add_argument("--clients", type=int, default=20, help="websocket clients (default 20)")
    p.add_argument("--rate", type=float, default=200.0, help="REST requests per second (default 200)")
    p.add_argument("--baseline", action="store_true", help="first a run of the same length without any load")
    p.add_argument("--url", help="use this running console instead of starting one (loopback only)")
    p.add_argument("--token", help="API token of the console at --url")
    p.add_argument("--json", type=Path, help="also write the figures to this file")
    p.add_argument("--keep", type=Path, help="keep the started console's data directory and log here")
    p.add_argument("--watchdog-s", type=float, help="watchdog limit of the console started here [s] (default: the console's)")
    a = p.parse_args()
    if not (0 < a.duration <= 600 and 0 <= a.clients <= 200 and 0 <= a.rate <= 2000):
        p.error("keep it bounded: 0 < duration ≤ 600 s, clients ≤ 200, rate ≤ 2000/s")
    if a.url and not _is_loopback(a.url):
        p.error("the benchmark only loads a console on a loopback address")

    signal.signal(signal.SIGALRM, _too_long)
    signal.alarm(int((a.duration * (2 if a.baseline else 1)) + 180))
    proc = None
    tmp = tempfile.TemporaryDirectory(prefix="fibril-load-")
    try:
        url, token = a.url, a.token
        if url is None:
            token = "load-benchmark-token"
            proc, url = start_server(a.keep or Path(tmp.name) / "data", token, a.watchdog_s)
        results: dict[str, Any] = {}
        if a.baseline:
            results["baseline"] = asyncio.run(one_run(url, token, a.duration, 0, 0.0))
            _print("baseline (no load)", results["baseline"])
        results["load"] = asyncio.run(one_run(url, token, a.duration, a.clients, a.rate))
        _print("under load", results["load"])
        if a.json:
            a.json.parent.mkdir(parents=True, exist_ok=True)
            a.json.write_text(json.dumps(results, indent=2))
        r = results["load"]
        ok = (r["status"] == "completed" and r["rest"]["errors"] == 0 and not r["ws"]["errors"] and r["stored"]["none_lost"])
        print("\nresult: " + ("no errors, no lost ticks" if ok else
                               f"run {r['status']}, REST errors {r['rest']['errors']}, websocket errors {len(r['ws']['errors'])}, "
                               f"ticks lost: {not r['stored']['none_lost']}"))
        return 0 if ok else 1
    finally:
        signal.alarm(0)
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
        tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
