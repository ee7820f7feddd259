"""Console under load: a long run on the twin while websocket clients stream it and a bounded REST load runs.

Starts `fibril serve` (twin, fresh SQLite in a temporary directory) on 127.0.0.1, runs one creep (or
step) test of `--seconds`, with `--clients` websocket clients reading /ws/live and `--rps` GETs per
second of /api/rig, /api/samples and /api/runs. Beside it, in the same time window, it measures the
machine's own scheduling floor with `cyclictest` (rt-tests) or, where that is missing, a small Python
process doing the same absolute-deadline wake-ups; cyclictest runs on the CPU the loop's process is
pinned to (`--floor-cpu`), so both see the same core's stalls. Prints:

- loop lateness p50/p99/p99.9/max and ticks later than one period (the run's stored `late_s` column),
- the floor's figures on the same scale: cyclictest skips the periods a late wake-up overran, so its
  late wake-ups are also counted as the ticks a loop that keeps every tick would run late through
  them (a stall of L makes ⌈L/T⌉ − 1 ticks later than one period T); both loop and floor also show
  their number of stalls (runs of late ticks, and late wake-ups),
- per websocket client: frames/s and ticks received vs produced, gaps,
- REST latency p50/p99 and errors,
- the console's CPU use, its loop's process included (/proc/<pid>/stat).

    .venv/bin/python benchmarks/console_load.py --seconds 20 --clients 3 --rps 10
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import orjson
from websockets.asyncio.client import connect

from _serve import serve

GOAL_P99_S = 250e-6
GOAL_CLIENTS = 3
GOAL_RPS = 10.0
REST_PATHS = ("/api/rig", "/api/samples", "/api/runs")


def _stat(pid: int) -> list[str]:
    """Fields of /proc/<pid>/stat from the third on (after the command name)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat[stat.rindex(")") + 2:].split()


def _cpu_s(pid: int) -> float:
    """User + system CPU time so far of a process and its running children (the loop's process) [s]."""
    total = 0
    for p in [pid, *_children(pid)]:
        try:
            fields = _stat(p)
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15)
    return total / os.sysconf("SC_CLK_TCK")


def loop_cpu(console_pid: int) -> int | None:
    """The CPU the console's loop process is pinned to (None: not pinned, or the loop is a thread of the console)."""
    for pid in _children(console_pid):
        try:
            if b"app.loop.process" not in Path(f"/proc/{pid}/cmdline").read_bytes():
                continue
            cpus = os.sched_getaffinity(pid)
        except OSError:
            continue
        return next(iter(cpus)) if len(cpus) == 1 else None
    return None


def _children(pid: int) -> list[int]:
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int(_stat(int(entry.name))[1]) == pid:
                    kids.append(int(entry.name))
            except OSError:
                continue
    return kids


def _others_cpu_s(exclude: set[int]) -> dict[int, float]:
    """User + system CPU time so far of every process except `exclude` [s], by PID (/proc/<pid>/stat).

    Per process rather than /proc/stat's machine total: that total is sampled at the scheduler's
    tick and misses most of a loop that runs for tens of µs at each millisecond, while a process's
    own figures are exact, so "machine minus console" came out below zero.
    """
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) not in exclude:
            try:
                fields = _stat(int(entry.name))
            except OSError:
                continue
            # utime + stime, and cutime + cstime: the children it has waited for (short-lived jobs)
            out[int(entry.name)] = sum(int(v) for v in fields[11:15]) / os.sysconf("SC_CLK_TCK")
    return out


def _steal_s() -> float:
    """Time the hypervisor ran something else while this machine's CPUs wanted to run, summed over CPUs [s]."""
    v = Path("/proc/stat").read_text().splitlines()[0].split()
    return int(v[8]) / os.sysconf("SC_CLK_TCK") if len(v) > 8 else 0.0


def _others_delta_s(before: dict[int, float], after: dict[int, float]) -> float:
    """CPU the other processes used between two snapshots (those started meanwhile count in full)."""
    return sum(v - before.get(pid, 0.0) for pid, v in after.items())


def _fifo_threads(pid: int, priority: int) -> int:
    """Put every thread of `pid` already below `priority` (SCHED_OTHER ones) on SCHED_FIFO `priority`; returns how many."""
    n = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        tid = int(task.name)
        try:
            if os.sched_getscheduler(tid) == os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                n += 1
        except (PermissionError, ProcessLookupError):
            pass
    return n


def _renice_threads(pid: int, nice: int) -> int:
    """Set the nice value of every SCHED_OTHER thread of `pid`; returns how many."""
    n = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        tid = int(task.name)
        try:
            if os.sched_getscheduler(tid) == os.SCHED_OTHER:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
                n += 1
        except (PermissionError, ProcessLookupError):
            pass
    return n


# -- the console -----------------------------------------------------------------------------
@dataclass
class Console:
    proc: subprocess.Popen[bytes]
    url: str
    log: Path

    @property
    def ws_url(self) -> str:
        return self.url.replace("http://", "ws://") + "/ws/live"


def start_console(data_dir: Path, viser: bool, settings: dict[str, str] | None = None) -> Console:
    log = data_dir.parent / "console.log"
    proc, url = serve(data_dir, {"FIBRIL_VISER_ENABLED": "true" if viser else "false", **(settings or {})}, log)
    return Console(proc, url, log)


def stop_console(c: Console) -> None:
    if c.proc.poll() is None:
        c.proc.send_signal(signal.SIGTERM)
        try:
            c.proc.wait(20)
        except subprocess.TimeoutExpired:
            c.proc.kill()
            c.proc.wait(5)


# -- the scheduling floor --------------------------------------------------------------------
_PY_FLOOR = r"""
import sys, time
period_ns, n = int(sys.argv[1]), int(sys.argv[2])
clock = time.monotonic_ns
late = []
t0 = clock() + period_ns
for k in range(n):
    d = t0 + k * period_ns
    r = d - clock()
    if r > 0:
        time.sleep(r * 1e-9)
    late.append(clock() - d)
print(" ".join(str(x // 1000) for x in late))
"""


@dataclass
class Floor:
    tool: str
    proc: subprocess.Popen[str]
    period_s: float
    aligned: bool = False  # on the loop's own deadlines (floor.c): lateness per tick, paired with the loop's


_FLOOR_C = Path(__file__).with_name("floor.c")


def build_floor(out_dir: Path) -> Path | None:
    """Compile floor.c into `out_dir` (None: no C compiler, or it failed; the reason is printed)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        print("floor: no C compiler found; falling back to cyclictest", flush=True)
        return None
    exe = out_dir / "floor"
    r = subprocess.run([cc, "-O2", "-Wall", "-o", str(exe), str(_FLOOR_C)], capture_output=True, text=True)
    if r.returncode != 0:
        print(f"floor: building floor.c failed, falling back to cyclictest:\n{r.stderr}", flush=True)
        return None
    return exe


def start_floor(seconds: float, period_s: float, priority: int, cpu: int | None = None,
                aligned: tuple[Path, int] | None = None) -> Floor:
    """Measure wake-up lateness of a plain periodic thread at the loop's period, for `seconds` (on `cpu` if given).

    `aligned` = (floor executable, the loop's epoch [CLOCK_MONOTONIC ns]): wake at the loop's own
    deadlines from 0.1 s from now for `seconds` + 3 s, keeping every tick like the loop does.
    Otherwise cyclictest, or where that is missing a Python sleep loop, at its own phase.
    """
    n = int(seconds / period_s)
    if aligned is not None:
        exe, epoch_ns = aligned
        period_ns = int(round(period_s * 1e9))
        first_k = (time.monotonic_ns() + 100_000_000 - epoch_ns) // period_ns + 1
        n_aligned = int((seconds + 3.0) / period_s)
        cmd = [str(exe), str(epoch_ns), str(period_ns), str(first_k), str(n_aligned), str(priority),
               str(-1 if cpu is None else cpu)]
        where = f", CPU {cpu}" if cpu is not None else ""
        return Floor(f"C thread on the loop's deadlines (floor.c, FIFO {priority}{where})",
                     subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), period_s,
                     aligned=True)
    exe = shutil.which("cyclictest")
    if exe:
        cmd = [exe, "-t1", "-p", str(priority), "-i", str(int(period_s * 1e6)), "-l", str(n), "-q", "-h", "20000"]
        if cpu is not None:
            cmd[1:1] = ["-a", str(cpu)]
        return Floor(" ".join(Path(cmd[0]).name if i == 0 else a for i, a in enumerate(cmd)),
                     subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True), period_s)
    cmd = [sys.executable, "-c", _PY_FLOOR, str(int(period_s * 1e9)), str(n)]
    return Floor("python sleep loop (cyclictest not found)",
                 subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), period_s)


def finish_floor(f: Floor, timeout_s: float, run_first_k: int | None = None, run_ticks: int = 0) -> dict[str, Any]:
    """Floor figures [s]: p50/p99/p99.9/max lateness and wake-ups later than one period.

    An aligned floor is cut to the run's own ticks (`run_first_k` = the loop's tick index of the
    run's first tick): its tick i then had the same deadline as the run's tick i.
    """
    out, err = f.proc.communicate(timeout=timeout_s)
    if f.aligned:
        lines = out.split()
        if f.proc.returncode != 0 or not lines:
            return {"tool": f.tool, "error": (err or out).strip()[-500:]}
        first_k = int(lines[0])
        late_all = np.array([int(x) for x in lines[1:]], dtype=float) * 1e-9
        if run_first_k is None:
            return {"tool": f.tool, "error": "the run's first deadline is unknown; cannot pair the ticks"}
        i0 = run_first_k - first_k
        if i0 < 0 or i0 + run_ticks > late_all.size:
            return {"tool": f.tool, "error": f"the floor covered ticks {first_k}..{first_k + late_all.size - 1}, "
                                             f"the run {run_first_k}..{run_first_k + run_ticks - 1}"}
        late = late_all[i0:i0 + run_ticks]
        return {"tool": f.tool, **_percentiles(late, f.period_s), "wakeups_over_period": stall_episodes(late, f.period_s),
                "stalls": stall_list(late, f.period_s), "late_s": late}
    if f.tool.startswith("cyclictest"):
        hist = [(int(a), int(b)) for a, b in re.findall(r"^(\d+)\s+(\d+)\s*$", out, re.M)]
        overflow_m = re.search(r"Histogram Overflows:\s*(\d+)", out)
        overflows = int(overflow_m.group(1)) if overflow_m else 0
        max_m = re.search(r"Max Latencies:\s*(\d+)", out)
        us = np.repeat([a for a, _ in hist], [b for _, b in hist]).astype(float)
        us = np.concatenate([us, np.full(overflows, float(max_m.group(1)) if max_m else np.inf)])
    else:
        us = np.array([float(x) for x in out.split()])
    if us.size == 0:
        return {"tool": f.tool, "error": out.strip()[-500:]}
    late = us * 1e-6
    figs = {"tool": f.tool, **_percentiles(late, f.period_s)}
    if f.tool.startswith("cyclictest"):
        # cyclictest skips the intervals a late wake-up overran: one sample stands for a whole stall.
        # The loop keeps every tick, so the same stall makes it late for several ticks; count the
        # floor in those ticks (see tick_equivalent) and keep cyclictest's own count beside it.
        figs["wakeups_over_period"] = figs["late_over_period"]
        figs["late_over_period"] = tick_equivalent(late, f.period_s)
    return figs


def paired(loop_late_s: np.ndarray, floor_late_s: np.ndarray, period_s: float) -> dict[str, Any]:
    """Tick by tick on the same deadlines: which late ticks of the loop the machine's floor shared.

    A tick only the loop ran more than a period late either fell in a stall the floor also felt
    (the floor late too, by less than a period: e.g. two stalls with a gap between them the floor
    got first) or is the console's own: the floor on time (≤ GOAL_P99_S late) at that deadline.
    """
    lo, fl = loop_late_s > period_s, floor_late_s > period_s
    own = np.flatnonzero(lo & ~fl)
    excess = loop_late_s - floor_late_s
    calm = floor_late_s <= GOAL_P99_S
    return {"both": int(np.count_nonzero(lo & fl)), "loop_only": int(own.size), "floor_only": int(np.count_nonzero(fl & ~lo)),
            "loop_only_floor_on_time": int(np.count_nonzero(floor_late_s[own] <= GOAL_P99_S)),
            "loop_only_ticks": [{"seq": int(i), "loop_late_s": float(loop_late_s[i]), "floor_late_s": float(floor_late_s[i])}
                                for i in own[:50]],
            "extra_late_s_median": float(np.median(loop_late_s[lo] - floor_late_s[lo])) if lo.any() else None,
            # How much later than the floor the loop was, at any deadline (inside a stall both felt, the
            # order in which two threads get the core back decides it) and where the floor was on time
            # (the machine let a thread run: what remains is the console's own delay).
            "excess_max_s": float(np.max(excess)) if excess.size else None,
            "excess_over_goal_ticks": int(np.count_nonzero(excess > GOAL_P99_S)),
            "excess_floor_on_time_max_s": float(np.max(excess[calm])) if calm.any() else None,
            "excess_floor_on_time_over_goal_ticks": int(np.count_nonzero(excess[calm] > GOAL_P99_S))}


def tick_equivalent(wake_late_s: np.ndarray, period_s: float) -> int:
    """Ticks later than one period that a loop keeping every tick would show for these wake-up latencies.

    A wake-up late by L leaves a tick-keeping loop behind by L: it runs that tick L late, the next
    ≈ L − T late, and so on, so ⌈L/T⌉ − 1 of them are later than one period T.
    """
    over = wake_late_s[wake_late_s > period_s]
    return int(np.sum(np.ceil(over / period_s) - 1))


def stall_list(late_s: np.ndarray, period_s: float) -> list[dict[str, float]]:
    """Each stall of a tick-keeping loop: its first tick's lateness [s] and how many ticks ran later than one period."""
    over = late_s > period_s
    out = []
    i = 0
    while i < over.size:
        if over[i]:
            j = i
            while j < over.size and over[j]:
                j += 1
            out.append({"first_late_s": float(late_s[i]), "late_ticks": j - i})
            i = j
        else:
            i += 1
    return out


def stall_episodes(late_s: np.ndarray, period_s: float) -> int:
    """Stalls of a tick-keeping loop: runs of consecutive ticks later than one period (one per stall)."""
    over = late_s > period_s
    return int(np.count_nonzero(over[1:] & ~over[:-1]) + (1 if over.size and over[0] else 0))


def _percentiles(late_s: np.ndarray, period_s: float) -> dict[str, Any]:
    return {
        "ticks": int(late_s.size),
        "p50_s": float(np.percentile(late_s, 50)),
        "p99_s": float(np.percentile(late_s, 99)),
        "p999_s": float(np.percentile(late_s, 99.9)),
        "max_s": float(np.max(late_s)),
        "late_over_period": int(np.count_nonzero(late_s > period_s)),
    }


# -- load ------------------------------------------------------------------------------------
@dataclass
class WsClient:
    """One /ws/live reader: counts what it receives of the run."""

    index: int
    run_id: int | None = None
    frames: list[float] = field(default_factory=list)
    ticks: int = 0
    expect_seq: int = 0
    seq_breaks: int = 0
    gaps: int = 0
    gap_ticks: int = 0
    ended: asyncio.Event = field(default_factory=asyncio.Event)
    connected: asyncio.Event = field(default_factory=asyncio.Event)
    error: str | None = None

    async def run(self, url: str) -> None:
        try:
            async with connect(url, max_size=None, open_timeout=20) as ws:
                async for raw in ws:
                    msg = orjson.loads(raw)
                    self.connected.set()
                    kind = msg.get("type")
                    if self.run_id is None and kind in ("ticks", "run") and msg.get("run_id") is not None:
                        self.run_id = msg["run_id"]  # the benchmark's one run; frames may beat the POST's answer
                    if kind == "ticks" and msg["run_id"] == self.run_id:
                        self.frames.append(time.monotonic())
                        if msg["seq0"] != self.expect_seq:
                            self.seq_breaks += 1
                        self.ticks += msg["n"]
                        self.expect_seq = msg["seq0"] + msg["n"]
                    elif kind == "gap" and msg["run_id"] == self.run_id:
                        self.gaps += 1
                        self.gap_ticks += msg["to_seq"] - msg["from_seq"]
                        self.expect_seq = msg["to_seq"]
                    elif kind == "run" and msg.get("run_id") == self.run_id and msg["event"] in (
                            "completed", "aborted", "failed"):
                        self.ended.set()
                        return
        except Exception as exc:  # noqa: BLE001 — a client's failure is a figure, not a crash of the benchmark
            self.error = f"{type(exc).__name__}: {exc}"
            self.connected.set()
            self.ended.set()


async def rest_load(url: str, rps: float, stop: asyncio.Event, latencies: list[float], errors: list[str],
                    skipped: list[int]) -> None:
    """GETs at a fixed rate (at most 8 in flight; requests that would exceed that are skipped and counted)."""
    if rps <= 0:
        return
    in_flight: set[asyncio.Task[None]] = set()
    async with httpx.AsyncClient(base_url=url, timeout=10) as http:

        async def one(path: str) -> None:
            t = time.perf_counter()
            try:
                r = await http.get(path)
                if r.status_code != 200:
                    errors.append(f"{path}: {r.status_code}")
                else:
                    latencies.append(time.perf_counter() - t)
            except httpx.HTTPError as exc:
                errors.append(f"{path}: {type(exc).__name__}")

        k = 0
        t0 = time.monotonic()
        while not stop.is_set():
            if len(in_flight) >= 8:
                skipped.append(k)
            else:
                task = asyncio.create_task(one(REST_PATHS[k % len(REST_PATHS)]))
                in_flight.add(task)
                task.add_done_callback(in_flight.discard)
            k += 1
            await asyncio.sleep(max(0.0, t0 + k / rps - time.monotonic()))
        if in_flight:
            await asyncio.wait(in_flight, timeout=10)


def protocol(kind: str, seconds: float) -> dict[str, Any]:
    if kind == "step":
        return {"kind": "step", "preload_uN": 0.2, "step_uN": 0.5, "step_at_s": min(1.0, seconds / 2), "duration_s": seconds}
    preload_s = min(1.0, seconds / 4)
    return {"kind": "creep", "preload_uN": 0.1, "preload_s": preload_s, "hold_uN": 1.0, "ramp_s": 0.05,
            "hold_s": seconds - preload_s - 0.05}


async def bench(c: Console, args: argparse.Namespace) -> dict[str, Any]:
    async with httpx.AsyncClient(base_url=c.url, timeout=30) as http:
        r = await http.post("/api/samples", json={"label": "benchmark fibril", "length_um": 50.0, "diameter_nm": 200.0})
        r.raise_for_status()
        sample_id = r.json()["id"]
        rig = (await http.get("/api/rig")).json()["rig"]
        period_s = rig["period_s"]

        clients = [WsClient(i) for i in range(args.clients)]
        tasks = [asyncio.create_task(cl.run(c.ws_url)) for cl in clients]
        await asyncio.wait_for(asyncio.gather(*(cl.connected.wait() for cl in clients)), 30)

        floor_cpu = None if args.floor_cpu == "none" else loop_cpu(c.proc.pid) if args.floor_cpu == "loop" \
            else int(args.floor_cpu)
        aligned = (args.floor_exe, rig["loop_epoch_monotonic_ns"]) if args.floor_exe else None
        floor = start_floor(args.seconds, period_s, args.floor_priority, floor_cpu, aligned)
        if aligned is not None:
            await asyncio.sleep(0.2)  # its first deadline is 0.1 s ahead: the run's first tick must come after it
        spy = None
        if args.py_spy:
            # Samples the thread holding the GIL (--gil) without pausing the console (--nonblocking).
            spy = subprocess.Popen([args.py_spy_exe, "record", "--pid", str(c.proc.pid), "--gil", "--threads",
                                    "--nonblocking", "--rate", "1000", "--duration", str(int(args.seconds)),
                                    "--format", "raw", "--output", str(args.py_spy)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        stop = asyncio.Event()
        latencies: list[float] = []
        errors: list[str] = []
        skipped: list[int] = []
        if args.fifo_console:
            print(f"diagnostic: {_fifo_threads(c.proc.pid, args.fifo_console)} console threads put on SCHED_FIFO "
                  f"{args.fifo_console}", flush=True)
        if args.nice_console is not None:
            print(f"diagnostic: {_renice_threads(c.proc.pid, args.nice_console)} console threads at nice "
                  f"{args.nice_console}", flush=True)
        ours = {os.getpid(), c.proc.pid, *_children(c.proc.pid), *_children(os.getpid())}
        cpu0, others0, steal0, t0 = _cpu_s(c.proc.pid), _others_cpu_s(ours), _steal_s(), time.monotonic()
        r = await http.post("/api/runs", json={"sample_id": sample_id, "protocol": protocol(args.kind, args.seconds)})
        r.raise_for_status()
        run_id = r.json()["id"]
        rest = asyncio.create_task(rest_load(c.url, args.rps, stop, latencies, errors, skipped))
        deadline = t0 + args.seconds + 60
        while True:
            if clients and all(cl.ended.is_set() for cl in clients):
                break
            if not clients or time.monotonic() > t0 + args.seconds:
                status = (await http.get(f"/api/runs/{run_id}")).json()["status"]
                if status not in ("pending", "running"):
                    break
            if time.monotonic() > deadline:
                raise SystemExit(f"run {run_id} did not end within {args.seconds + 60:.0f} s")
            await asyncio.sleep(0.2)
        ours |= {*_children(c.proc.pid), *_children(os.getpid())}
        cpu1, others1, steal1, t1 = _cpu_s(c.proc.pid), _others_cpu_s(ours), _steal_s(), time.monotonic()
        stop.set()
        await rest
        if tasks:
            await asyncio.wait(tasks, timeout=5)
        for t in tasks:
            t.cancel()
        if spy is not None:
            await asyncio.to_thread(spy.wait, 60)

        for _ in range(100):
            run = (await http.get(f"/api/runs/{run_id}")).json()
            if run["status"] not in ("pending", "running"):
                break
            await asyncio.sleep(0.1)
        data = (await http.get(f"/api/runs/{run_id}/data", params={"format": "json"})).json()
        late_s = np.asarray(data["data"]["late_us"], dtype=float) * 1e-6
        started = next((e["data"] for e in run["events"] if e["kind"] == "started"), None) or {}
        first_k = None
        if "first_deadline_monotonic_ns" in started:
            first_k = (started["first_deadline_monotonic_ns"] - rig["loop_epoch_monotonic_ns"]) // int(round(period_s * 1e9))
        floor_fig = await asyncio.to_thread(finish_floor, floor, 60, first_k, late_s.size)
        if args.lateness_npz:
            out = args.lateness_npz if args.repeat == 1 else args.lateness_npz.with_name(
                f"{args.lateness_npz.stem}-{args.run_index + 1}{args.lateness_npz.suffix or '.npz'}")
            np.savez(out, loop_late_s=late_s, floor_late_s=floor_fig.get("late_s", np.empty(0)))

    produced = int(run["stored_ticks"])
    duration = produced * period_s
    per_client = []
    for cl in clients:
        if cl.run_id not in (None, run_id):
            cl.error = f"followed run {cl.run_id}, not {run_id}"
        in_run = cl.frames
        span = (in_run[-1] - in_run[0]) if len(in_run) > 1 else 0.0
        per_client.append({"frames": len(in_run), "frames_per_s": (len(in_run) - 1) / span if span > 0 else 0.0,
                           "ticks_received": cl.ticks, "ticks_produced": produced, "gaps": cl.gaps,
                           "gap_ticks": cl.gap_ticks, "seq_breaks": cl.seq_breaks, "error": cl.error})
    lat = np.asarray(latencies)
    return {
        "run": {"id": run_id, "kind": args.kind, "status": run["status"], "failure_reason": run.get("failure_reason"),
                "expected_ticks": run["expected_ticks"],
                "stored_ticks": produced, "period_s": period_s, "timing": run["timing"]},
        "loop": {**_percentiles(late_s, period_s), "wakeups_over_period": stall_episodes(late_s, period_s),
                 "stalls": stall_list(late_s, period_s)} if late_s.size else {},
        "floor": {k: v for k, v in floor_fig.items() if k != "late_s"},
        "paired": paired(late_s, floor_fig["late_s"], period_s) if "late_s" in floor_fig else None,
        "clients": per_client,
        "rest": {"requests": int(lat.size) + len(errors), "rps": args.rps,
                 "p50_s": float(np.percentile(lat, 50)) if lat.size else None,
                 "p99_s": float(np.percentile(lat, 99)) if lat.size else None,
                 "errors": len(errors), "error_examples": sorted(set(errors))[:5],
                 "skipped_8_in_flight": len(skipped)},
        "cpu": {"console_cpu_s": cpu1 - cpu0, "wall_s": t1 - t0, "percent_of_one_core": 100 * (cpu1 - cpu0) / (t1 - t0),
                "cores": os.cpu_count(), "run_s": duration,
                "others_cores": _others_delta_s(others0, others1) / (t1 - t0),
                "steal_cores": (steal1 - steal0) / (t1 - t0),
                "loadavg": Path("/proc/loadavg").read_text().split()[:3]},
    }


# -- report ----------------------------------------------------------------------------------
def _us(v: float | None) -> str:
    return "—" if v is None else f"{v * 1e6:9.1f}"


def report(fig: dict[str, Any], args: argparse.Namespace) -> None:
    run, loop, floor = fig["run"], fig["loop"], fig["floor"]
    prio = (run["timing"] or {}).get("priority", {})
    print(f"console load: {args.kind} run of {args.seconds:g} s, {args.clients} websocket clients, {args.rps:g} GET/s, "
          f"{fig['cpu']['cores']} cores")
    print(f"run {run['id']}: {run['status']}, {run['stored_ticks']}/{run['expected_ticks']} ticks stored, "
          f"period {run['period_s'] * 1e3:g} ms, real-time priority {'granted' if prio.get('granted') else 'NOT granted'}"
          f" ({prio.get('detail', '?')})")
    if run.get("failure_reason"):
        print(f"  the run ended early: {run['failure_reason']}")
    print()
    print(f"{'lateness [µs]':28s}{'p50':>10s}{'p99':>10s}{'p99.9':>10s}{'max':>10s}   ticks > 1 period")
    for name, f in (("console loop", loop), ("machine floor", floor)):
        if "p50_s" not in f:
            print(f"{name[:28]:28s}  (no figures: {f.get('error', '')})")
            continue
        wake = f" ({f['wakeups_over_period']} stalls)" if "wakeups_over_period" in f else ""
        print(f"{name[:28]:28s}{_us(f['p50_s'])} {_us(f['p99_s'])} {_us(f['p999_s'])} {_us(f['max_s'])}   "
              f"{f['late_over_period']} of {f['ticks']}{wake}")
    if floor.get("tool"):
        print(f"  floor tool: {floor['tool']}")
        if "wakeups_over_period" in floor and floor["tool"].startswith("cyclictest"):
            print("  cyclictest skips the intervals a late wake-up overran; its late wake-ups (stalls) are counted here "
                  "in the ticks a loop keeping every tick would run late through them (⌈L/T⌉ − 1 per stall of L)")
    pair = fig.get("paired")
    if pair:
        print(f"  tick by tick on the same deadlines: late in both {pair['both']}, only the loop {pair['loop_only']} "
              f"(with the floor on time, ≤ {GOAL_P99_S * 1e6:.0f} µs late: {pair['loop_only_floor_on_time']}), "
              f"only the floor {pair['floor_only']}"
              + (f"; the loop's late ticks were a median {pair['extra_late_s_median'] * 1e6:.0f} µs later than the floor's"
                 if pair["extra_late_s_median"] is not None else ""))
        if pair["excess_max_s"] is not None:
            print(f"  the loop later than the floor: at most {pair['excess_max_s'] * 1e6:.0f} µs, by more than "
                  f"{GOAL_P99_S * 1e6:.0f} µs at {pair['excess_over_goal_ticks']} deadlines; where the floor was on time "
                  f"(≤ {GOAL_P99_S * 1e6:.0f} µs): at most {(pair['excess_floor_on_time_max_s'] or 0) * 1e6:.0f} µs, "
                  f"by more than {GOAL_P99_S * 1e6:.0f} µs at {pair['excess_floor_on_time_over_goal_ticks']}")
        print("  (the floor wakes at the loop's deadlines: its timer interrupt lands in the loop's spin, which puts ≈ 20 µs "
              "on the loop's p50 and more on its p99; --floor cyclictest measures without that)")
        for t in pair["loop_only_ticks"][:5]:
            print(f"    loop only: seq {t['seq']}: loop {t['loop_late_s'] * 1e6:.0f} µs late, floor {t['floor_late_s'] * 1e6:.0f} µs")
    print()
    cl = fig["clients"]
    if cl:
        fps = [c["frames_per_s"] for c in cl]
        print(f"websocket clients: frames/s min {min(fps):.1f} / median {statistics.median(fps):.1f} / max {max(fps):.1f}")
        for i, c in enumerate(cl):
            print(f"  client {i}: {c['ticks_received']}/{c['ticks_produced']} ticks received, {c['frames']} frames, "
                  f"{c['gaps']} gap markers ({c['gap_ticks']} ticks skipped), {c['seq_breaks']} unannounced seq breaks"
                  + (f", error {c['error']}" if c["error"] else ""))
    rest = fig["rest"]
    print(f"REST: {rest['requests']} GETs, p50 {_us(rest['p50_s']).strip()} µs, p99 {_us(rest['p99_s']).strip()} µs, "
          f"{rest['errors']} errors" + (f" {rest['error_examples']}" if rest["errors"] else "")
          + (f", {rest['skipped_8_in_flight']} not sent (8 already waiting)" if rest["skipped_8_in_flight"] else ""))
    cpu = fig["cpu"]
    print(f"console CPU: {cpu['console_cpu_s']:.1f} s over {cpu['wall_s']:.1f} s = {cpu['percent_of_one_core']:.0f} % of one core")
    print(f"rest of the machine: {cpu['others_cores']:.2f} of {cpu['cores']} cores used by other processes "
          f"(besides the console and this script); load average {' '.join(cpu['loadavg'])}; "
          f"stolen by the hypervisor: {cpu['steal_cores']:.3f} cores")
    print()
    if "p99_s" in loop and "late_over_period" in floor:
        goal_load = args.clients <= GOAL_CLIENTS and args.rps <= GOAL_RPS
        p99_ok = loop["p99_s"] <= GOAL_P99_S
        late_ok = loop["late_over_period"] <= floor["late_over_period"]
        tag = "goal" if goal_load else "reference (load above the goal's 3 clients + 10 GET/s)"
        print(f"{tag}: p99 ≤ 250 µs: {'yes' if p99_ok else 'NO'} ({loop['p99_s'] * 1e6:.0f} µs); "
              f"late ticks ≤ floor: {'yes' if late_ok else 'NO'} ({loop['late_over_period']} vs {floor['late_over_period']})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=60.0, help="length of the run [s] (default 60)")
    p.add_argument("--clients", type=int, default=10, help="websocket clients (default 10)")
    p.add_argument("--rps", type=float, default=10.0, help="REST GETs per second (default 10)")
    p.add_argument("--kind", choices=("creep", "step"), default="creep", help="protocol of the run (default creep)")
    p.add_argument("--floor", choices=("aligned", "cyclictest"), default="aligned",
                   help="the scheduling floor: a C thread on the loop's own deadlines (floor.c, built with cc; "
                        "default), or cyclictest at its own phase")
    p.add_argument("--floor-priority", type=int, default=80, help="SCHED_FIFO priority of the floor (default 80)")
    p.add_argument("--floor-cpu", default="loop", metavar="loop|none|N",
                   help="CPU of the floor: the one the loop's process is pinned to (default), none, or a number")
    p.add_argument("--no-viser", action="store_true", help="run the console without its 3D view")
    p.add_argument("--json", type=Path, help="also write the figures to this file")
    p.add_argument("--lateness-npz", type=Path, metavar="OUT",
                   help="also save the lateness of every tick of the loop and the aligned floor [s] (numpy .npz; with --repeat, OUT-1.npz, OUT-2.npz, …)")
    p.add_argument("--set", action="append", default=[], metavar="FIBRIL_NAME=VALUE", type=_setting,
                   help="a console setting for the run (repeatable), e.g. --set FIBRIL_LOOP_SPIN_US=0")
    p.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="N runs, each on a fresh console, then a summary of the late ticks of loop and floor over all")
    p.add_argument("--fifo-console", type=int, default=0, metavar="PRIO",
                   help="diagnostic: put the console's other threads on SCHED_FIFO PRIO (below the loop's) so the "
                        "GIL's holder is not preempted by other processes")
    p.add_argument("--nice-console", type=int, metavar="N", help="diagnostic: nice value for the console's other threads")
    p.add_argument("--py-spy", type=Path, metavar="OUT",
                   help="profile the console during the run with py-spy (GIL holder, collapsed stacks to OUT)")
    p.add_argument("--py-spy-exe", default=shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy")),
                   help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.seconds < 2:
        p.error("--seconds must be at least 2")
    if args.repeat < 1:
        p.error("--repeat must be at least 1")
    figs = []
    build_dir = tempfile.TemporaryDirectory(prefix="fibril-floor-")
    args.floor_exe = build_floor(Path(build_dir.name)) if args.floor == "aligned" else None
    for i in range(args.repeat):
        args.run_index = i
        if args.repeat > 1:
            print(f"=== run {i + 1} of {args.repeat}", flush=True)
        with tempfile.TemporaryDirectory(prefix="fibril-bench-") as tmp:
            console = start_console(Path(tmp) / "data", viser=not args.no_viser, settings=dict(args.set))
            try:
                fig = asyncio.run(bench(console, args))
            finally:
                stop_console(console)
        report(fig, args)
        print(flush=True)
        figs.append(fig)
    if args.repeat > 1:
        summary(figs)
    if args.json:
        args.json.write_text(json.dumps(figs[0] if len(figs) == 1 else figs, indent=2))
    return 0


def _setting(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.startswith("FIBRIL_"):
        raise argparse.ArgumentTypeError(f"expected FIBRIL_NAME=VALUE, got {text!r}")
    return name, value


def summary(figs: list[dict[str, Any]]) -> None:
    """Late ticks of loop and floor over repeated runs: per run, in total, and how often the loop stayed at or under."""
    pairs = [(f["loop"].get("late_over_period"), f["floor"].get("late_over_period"), f["loop"].get("p99_s"))
             for f in figs]
    pairs = [(a, b, c) for a, b, c in pairs if a is not None and b is not None and c is not None]
    if not pairs:
        print("summary: no run gave loop and floor figures")
        return
    loop_late = [a for a, _, _ in pairs]
    floor_late = [b for _, b, _ in pairs]
    p99 = [c for _, _, c in pairs]
    at_or_under = sum(a <= b for a, b, _ in pairs)
    print(f"summary of {len(pairs)} runs: loop p99 median {statistics.median(p99) * 1e6:.0f} µs "
          f"(max {max(p99) * 1e6:.0f}); late ticks loop vs floor per run: "
          + ", ".join(f"{a}/{b}" for a, b, _ in pairs))
    print(f"  in total: loop {sum(loop_late)}, floor {sum(floor_late)} "
          f"(medians {statistics.median(loop_late):g} / {statistics.median(floor_late):g}); "
          f"loop at or under the floor in {at_or_under} of {len(pairs)} runs")
    paired_runs = [f["paired"] for f in figs if f.get("paired")]
    if paired_runs:
        print(f"  tick by tick ({len(paired_runs)} runs on the loop's deadlines): late only in the loop "
              f"{sum(p['loop_only'] for p in paired_runs)}, of them with the floor on time "
              f"{sum(p['loop_only_floor_on_time'] for p in paired_runs)}; late only in the floor "
              f"{sum(p['floor_only'] for p in paired_runs)}; deadlines where the loop was more than "
              f"{GOAL_P99_S * 1e6:.0f} µs later than the floor {sum(p['excess_over_goal_ticks'] for p in paired_runs)}, "
              f"of them with the floor on time {sum(p['excess_floor_on_time_over_goal_ticks'] for p in paired_runs)} "
              f"(the most there: {max((p['excess_floor_on_time_max_s'] or 0) for p in paired_runs) * 1e6:.0f} µs)")


if __name__ == "__main__":
    sys.exit(main())
