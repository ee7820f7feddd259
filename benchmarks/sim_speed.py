"""Speed of the full simulated closed loop (twin + controller + program + tick record), beside python-control.

Ours: `app.closed_loop.run_offline` on the paper's step experiment for each controller, as
`fibril simulate` runs it (sensor noise and quantisation on). Reference: the same closed loop
built with python-control (the optional `control` package) as an interconnection of a ZOH-sampled
plant (`sample_system`), static sensor and travel-clamp blocks and the controller as a discrete
nonlinear I/O system, run by `input_output_response` on a shorter horizon. Both get the same
noise sequence, so the script also prints how far their force records differ.

    .venv/bin/python benchmarks/sim_speed.py [--seconds 20] [--pc-seconds 1] [--repeats 7]

Prints medians over the repeats: ticks per second of wall time, × real time (ticks/s × period),
and the ratio ours / python-control.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.closed_loop import run_offline  # noqa: E402
from app.simulation import StepExperiment, build_loop  # noqa: E402
from app.ticks import COL  # noqa: E402
from controller import ControllerKind  # noqa: E402
from controller.laws import discretise_estimator, discretise_feedforward  # noqa: E402
from hardware.sim.paper_plant import continuous_matrices  # noqa: E402

_NOISE_BLOCK = 1024  # the twin draws its noise in blocks of this many (force, position) pairs


def _ours(exp: StepExperiment, repeats: int) -> tuple[float, float]:
    """(median wall seconds, median CPU seconds) of one run_offline of the experiment."""
    wall, cpu = [], []
    for _ in range(repeats):
        loop = build_loop(exp)
        t0, c0 = time.perf_counter(), time.thread_time()
        run_offline(loop)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return statistics.median(wall), statistics.median(cpu)


def _noise(exp: StepExperiment, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The twin's (force, position) noise sequence for n reads, drawn exactly as the twin draws it."""
    twin = exp.twin_params()
    rng = np.random.default_rng(twin.seed)
    blocks = [rng.standard_normal((2, _NOISE_BLOCK)) for _ in range(math.ceil(n / _NOISE_BLOCK))]
    raw = np.concatenate(blocks, axis=1)[:, :n]
    return raw[0] * twin.sensors.force_noise_n, raw[1] * twin.sensors.position_noise_m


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
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per run of our loop (default 20)")
    ap.add_argument("--pc-seconds", type=float, default=1.0, help="simulated seconds per python-control run (default 1)")
    ap.add_argument("--repeats", type=int, default=7, help="runs per figure; medians are printed (default 7)")
    args = ap.parse_args()
    try:
        import control
    except ImportError:
        control = None

    base = StepExperiment(duration_s=args.seconds, step_at_s=min(2.0, args.seconds / 2))
    period = base.twin.period_s
    n = int(round(args.seconds / period))
    print(f"closed loop on the twin, {n} ticks per run ({args.seconds:g} s simulated), median of {args.repeats}; "
          f"Python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    if control is not None:
        n_pc = int(round(args.pc_seconds / period))
        print(f"python-control {control.__version__}: input_output_response on {n_pc} ticks, median of {max(1, args.repeats // 2)}")
    print()
    print("ticks/s of wall time (× real time); CPU: ticks/s of the process's own CPU time, which a busy machine disturbs less")
    print(f"{'':<10}{'ours':^30}{'python-control':^30}{'ours / p-c':^16}{'max |Δf|':>10}")
    print(f"{'controller':<10}{'ticks/s':>12}{'× real':>8}{'CPU':>10}{'ticks/s':>12}{'× real':>8}{'CPU':>10}{'wall':>8}{'CPU':>8}{'[nN]':>10}")
    for kind in ControllerKind:
        exp = base.model_copy(update={"controller": kind})
        wall, cpu = _ours(exp, args.repeats)
        ours, ours_cpu = n / wall, n / cpu
        line = f"{kind.value:<10}{ours:>12,.0f}{ours * period:>8,.0f}{ours_cpu:>10,.0f}"
        if control is not None:
            short = exp.model_copy(update={"duration_s": args.pc_seconds, "step_at_s": min(exp.step_at_s, args.pc_seconds / 2)})
            pc_wall, pc_cpu, pc_f = _python_control(short, n_pc, max(1, args.repeats // 2))
            pc, pcc = n_pc / pc_wall, n_pc / pc_cpu
            ours_f = run_offline(build_loop(short))[:, COL["f_n"]]
            diff = float(np.max(np.abs(ours_f - pc_f)))
            line += f"{pc:>12,.0f}{pc * period:>8,.2f}{pcc:>10,.0f}{ours / pc:>8,.0f}{ours_cpu / pcc:>8,.0f}{diff * 1e9:>10.2g}"
        print(line)
    if control is None:
        print("\n(python-control not installed: `pip install control` for the side-by-side figures)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
