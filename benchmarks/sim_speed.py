"""Speed of the full simulated closed loop (twin + controller + program + tick record): Python, compiled, python-control.

Python: `app.closed_loop.run_offline` (the console's `ClosedLoop.tick`) on the paper's step
experiment for each controller, with sensor noise and quantisation on. Compiled: the same loop in
the numba kernel of `app.fastsim` (`run_compiled`: coefficient extraction, noise draw and kernel;
its one-off compile, or load from numba's on-disk cache, is timed apart and printed once).
Neither figure includes building the loop (`build_loop`). Reference: the same closed loop built
with python-control (the optional `control` package) as an interconnection of a ZOH-sampled
plant (`sample_system`), static sensor and travel-clamp blocks and the controller as a discrete
nonlinear I/O system, run by `input_output_response` on a shorter horizon. All three get the same
noise sequence, so the script also prints how far their force records differ.

    .venv/bin/python benchmarks/sim_speed.py [--seconds 20] [--pc-seconds 1] [--repeats 7]

Prints medians over the repeats: ticks per second of wall time and of the process's CPU time,
× real time (ticks/s × period), the ratios compiled / python-control and compiled / Python, and
the largest force difference of the compiled and the python-control records from the Python one.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path
from collections.abc import Callable
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app import fastsim  # noqa: E402
from app.loop.tick import ClosedLoop, run_offline  # noqa: E402
from app.simulation import StepExperiment, build_loop  # noqa: E402
from app.loop import COL  # noqa: E402
from controller import ControllerKind  # noqa: E402
from controller.laws import discretise_estimator, discretise_feedforward  # noqa: E402
from hardware.sim.paper_plant import continuous_matrices  # noqa: E402

def _timed(exp: StepExperiment, run: Callable[[ClosedLoop], np.ndarray], repeats: int) -> tuple[float, float, np.ndarray]:
    """(median wall seconds, median CPU seconds, rows of the last run) of `run` on freshly built loops."""
    wall, cpu, rows = [], [], np.empty(0)
    for _ in range(repeats):
        loop = build_loop(exp)
        t0, c0 = time.perf_counter(), time.thread_time()
        rows = run(loop)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return statistics.median(wall), statistics.median(cpu), rows


def _noise(exp: StepExperiment, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The twin's (force, position) noise sequence for n reads, drawn exactly as the twin draws it."""
    return fastsim.noise_sequence(exp.twin_params(), n)


def _quantise(value: float, lsb: float) -> float:
    return math.floor(value / lsb + 0.5) * lsb if lsb > 0 else value


def python_control_loop(exp: StepExperiment, n: int) -> tuple[Any, dict[str, np.ndarray], np.ndarray]:
    """(interconnected system, inputs by name, initial state) of the experiment's closed loop in python-control."""
    import control as ct

    twin = exp.twin_params()
    ts, kc, s0 = twin.period_s, twin.kc_n_per_m, twin.slack_position_m
    lim, sens = twin.limits, twin.sensors

    # Plant: state [q, q', x_el, x_el', x_ext] (deviations from slack), input v = command − s0.
    a, b = continuous_matrices(twin.piezo, twin.fibril.with_error(twin.model_error), kc)
    c = np.array([[kc, 0.0, -kc, 0.0, -kc], [1.0, 0.0, 0.0, 0.0, 0.0]])
    plant = ct.sample_system(
        ct.ss(a, b.reshape(-1, 1), c, np.zeros((2, 1)), inputs=["v"], outputs=["f_true", "q"], name="plant"),
        ts, method="zoh", name="plant",
    )

    def sensor_out(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> list[float]:
        f_true, q, nf, nx = (float(v) for v in u)
        return [_quantise(f_true + nf, sens.force_lsb_n), _quantise(q + s0 + nx, sens.position_lsb_m)]

    sensors = ct.nlsys(None, sensor_out, inputs=["f_true", "q", "nf", "nx"], outputs=["f", "x"], dt=ts, name="sensors")

    def clamp_out(t: float, x: np.ndarray, u: np.ndarray, params: dict[str, Any]) -> list[float]:
        cmd = float(u[0])
        cmd = lim.x_min_m if cmd < lim.x_min_m else lim.x_max_m if cmd > lim.x_max_m else cmd
        return [cmd - s0]

    travel = ct.nlsys(None, clamp_out, inputs=["u"], outputs=["v"], dt=ts, name="travel")

    # Controller: eq. 4–10 with the console's discretisation; state [I, ff1, ff2, est1, est2].
    settings = exp.controller_settings()
    kind = settings.kind
    use_ff, use_mec = kind is not ControllerKind.FB, kind is ControllerKind.TWO_DOF_MEC
    kp, ki_ts = settings.gains.kp_m_per_n, settings.gains.ki_m_per_n_s * ts
    ffs, est = discretise_feedforward(settings.nominal, ts), discretise_estimator(settings.nominal, ts)
    x_min, x_max = lim.x_min_m, lim.x_max_m
    fn, xn = _noise(exp, n + 1)
    f0 = _quantise(fn[0], sens.force_lsb_n)  # the zero reference: the loop's first read, at rest at slack
    x_p0 = _quantise(s0 + xn[0], sens.position_lsb_m)

    def law(x: np.ndarray, u: np.ndarray) -> tuple[float, list[float]]:
        r, f, xp = (float(v) for v in u)
        integ, g1, g2, h1, h2 = (float(v) for v in x)
        f_cmp = 0.0
        new_h = [h1, h2]
        if use_mec:
            e_in = xp - x_p0
            f_hat = est.c[0] * h1 + est.c[1] * h2 + est.d * e_in
            f_cmp = f_hat - (f - f0)
            new_h = list(est.a @ np.array([h1, h2]) + est.b * e_in)
        x_ff, new_g = 0.0, [g1, g2]
        if use_ff:
            w = r - f0 + f_cmp
            x_ff = ffs.c[0] * g1 + ffs.c[1] * g2 + ffs.d * w
            new_g = list(ffs.a @ np.array([g1, g2]) + ffs.b * w)
        base = x_p0 + x_ff
        lo, hi = x_min - base, x_max - base
        e = r - f
        cand = integ + ki_ts * e
        u_pi = kp * e + cand
        if u_pi > hi:
            x_fb, integ = hi, (cand if e <= 0.0 else integ)
        elif u_pi < lo:
            x_fb, integ = lo, (cand if e >= 0.0 else integ)
        else:
            x_fb, integ = u_pi, cand
        cmd = min(max(base + x_fb, x_min), x_max)
        return cmd, [integ, *new_g, *new_h]

    controller = ct.nlsys(
        lambda t, x, u, params: law(x, u)[1],
        lambda t, x, u, params: [law(x, u)[0]],
        inputs=["r", "f", "x"], outputs=["u"], states=5, dt=ts, name="controller",
    )
    loop = ct.interconnect(
        [plant, sensors, travel, controller], inputs=["r", "nf", "nx"], outputs=["f", "x", "u"], dt=ts, name="loop",
    )
    t = np.arange(n) * ts
    program = exp.program()
    inputs = {"t": t, "r": np.array([program.value(float(v)) for v in t]), "nf": fn[1:], "nx": xn[1:]}
    return loop, inputs, np.zeros(loop.nstates)


def _python_control(exp: StepExperiment, n: int, repeats: int) -> tuple[float, float, np.ndarray]:
    """(median wall seconds, median CPU seconds, force record) of input_output_response on n ticks."""
    import control as ct

    sysm, inp, x0 = python_control_loop(exp, n)
    u = np.vstack([inp["r"], inp["nf"], inp["nx"]])
    wall, cpu, resp = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        resp = ct.input_output_response(sysm, inp["t"], u, x0)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    assert resp is not None
    return statistics.median(wall), statistics.median(cpu), np.asarray(resp.outputs)[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run of the Python and compiled loops (default 20)")
    ap.add_argument("--pc-seconds", type=float, default=1.0, help="simulated seconds per python-control run (default 1)")
    ap.add_argument("--repeats", type=int, default=7, help="runs per figure; medians are printed (default 7)")
    args = ap.parse_args()
    try:
        import control
    except ImportError:
        control = None
    import numba

    base = StepExperiment(duration_s=args.seconds, step_at_s=min(2.0, args.seconds / 2))
    period = base.twin.period_s
    n = int(round(args.seconds / period))
    compile_s = fastsim.compile_kernel()
    loaded = sum(fastsim._kernel().stats.cache_hits.values()) > 0
    print(f"closed loop on the twin, {n} ticks per run ({args.seconds:g} s simulated), median of {args.repeats}; "
          f"Python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"compiled kernel (numba {numba.__version__}): {'loaded from the cache' if loaded else 'compiled'} "
          f"in {compile_s:.2f} s, once per process, not in the figures")
    if control is not None:
        n_pc = int(round(args.pc_seconds / period))
        print(f"python-control {control.__version__}: input_output_response on {n_pc} ticks, median of {max(1, args.repeats // 2)}")
    print()
    print("ticks/s of wall time, × real time (wall ticks/s × period), CPU: ticks/s of the process's own CPU time "
          "(a busy machine disturbs it less)")
    print(f"{'':<10}{'Python loop':^30}{'compiled':^36}{'python-control' if control else '':^30}".rstrip())
    head = f"{'controller':<10}{'ticks/s':>12}{'× real':>8}{'CPU':>10}{'ticks/s':>14}{'× real':>9}{'CPU':>13}"
    print(head + (f"{'ticks/s':>12}{'× real':>8}{'CPU':>10}" if control else ""))
    lines = []
    for kind in ControllerKind:
        exp = base.model_copy(update={"controller": kind})
        py_wall, py_cpu, py_rows = _timed(exp, run_offline, args.repeats)
        cc_wall, cc_cpu, cc_rows = _timed(exp, fastsim.run_compiled, args.repeats)
        py, pyc, cc, ccc = n / py_wall, n / py_cpu, n / cc_wall, n / cc_cpu
        same = bool(np.array_equal(py_rows, cc_rows))
        df_cc = float(np.max(np.abs(cc_rows[:, COL["f_n"]] - py_rows[:, COL["f_n"]])))
        line = f"{kind.value:<10}{py:>12,.0f}{py * period:>8,.0f}{pyc:>10,.0f}{cc:>14,.0f}{cc * period:>9,.0f}{ccc:>13,.0f}"
        ratio = f"{kind.value:<10}{cc / py:>10,.0f}{ccc / pyc:>8,.0f}"
        if control is not None:
            short = exp.model_copy(update={"duration_s": args.pc_seconds, "step_at_s": min(exp.step_at_s, args.pc_seconds / 2)})
            pc_wall, pc_cpu, pc_f = _python_control(short, n_pc, max(1, args.repeats // 2))
            pc, pcc = n_pc / pc_wall, n_pc / pc_cpu
            df_pc = float(np.max(np.abs(run_offline(build_loop(short))[:, COL["f_n"]] - pc_f)))
            line += f"{pc:>12,.0f}{pc * period:>8,.2f}{pcc:>10,.0f}"
            ratio += f"{cc / pc:>10,.0f}{ccc / pcc:>8,.0f}{py / pc:>10,.0f}{pyc / pcc:>8,.0f}"
        else:
            ratio += f"{'':>36}"
        ratio += f"{df_cc * 1e9:>12.2g}{'yes' if same else 'no':>6}" + (f"{df_pc * 1e9:>14.2g}" if control is not None else "")
        print(line)
        lines.append(ratio)
    print()
    print("ratios of ticks/s (wall, CPU); largest force difference from the Python loop's record, and whether "
          "every column of the compiled record equals it")
    print(f"{'':<10}{'compiled / Python':^18}{'compiled / p-c':^18}{'Python / p-c':^18}{'max |Δf| from Python [nN]':^34}".rstrip())
    print(f"{'controller':<10}{'wall':>10}{'CPU':>8}{'wall':>10}{'CPU':>8}{'wall':>10}{'CPU':>8}{'compiled':>12}{'same':>6}{'python-control':>16}")
    for ratio in lines:
        print(ratio)
    if control is None:
        print("\n(python-control not installed: `pip install control` for the side-by-side figures)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
