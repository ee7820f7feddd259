"""Compiled offline closed loop: a whole test of `ClosedLoop.tick` on the paper's twin in one numba kernel.

`run_offline` costs a few µs of plain Python per tick. For the case `fibril simulate` builds (the
paper plant of `hardware.sim.PaperPlant` behind a `SimulatedRig`, a `TwoDofController`, a
`Program` of Hold/Ramp/Sine segments, no limit monitor or rupture detector), `run_compiled`
runs the same test in one compiled function instead: plant update, sensor noise and ADC
quantisation, travel clamp, controller (eq. 4–10), force program, strain and the tick record.
Every coefficient is read from the objects of the built `ClosedLoop` (plant, filters, PI,
program), never re-derived, and the noise is the sequence the twin itself would draw (same
generator, same blocks), so the rows equal those of `run_offline` tick for tick: the kernel keeps
Python's operation order and numba compiles without fastmath. Any other loop goes through
`run_offline` (`run`).

numba is imported, and the kernel compiled (or loaded from numba's on-disk cache), on first
use, so importing this module costs nothing.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from controller import Hold, Program, Ramp, Sine, TwoDofController
from hardware.sim import PaperPlant, SimulatedRig, TwinParams
from hardware.sim.twin import NOISE_BLOCK

from .loop import COL, COLUMNS, NCOL, ClosedLoop, run_offline

Engine = Literal["compiled", "python"]
"""How an offline test runs: the compiled kernel where it applies (else Python), or always `ClosedLoop.tick`."""


_ROW = COLUMNS
"""The kernel writes its eleven values of a tick in this order (`cols` maps each to its column of the row)."""
_MODE = {(False, False): 0, (True, False): 1, (True, True): 2}  # (use_ff, use_mec): FB only, 2-DOF, 2-DOF + MEC
_HOLD, _RAMP, _SINE = 0, 1, 2
_F = NDArray[np.float64]
_I = NDArray[np.int64]


def ineligible_reason(loop: ClosedLoop) -> str | None:
    """Why the compiled kernel cannot run this loop, or None when it can."""
    rig = loop.rig
    if type(rig) is not SimulatedRig:
        return f"the rig is a {type(rig).__name__}, not the simulated twin"
    if type(rig.plant) is not PaperPlant:
        return f"the twin's plant is a {type(rig.plant).__name__}, not the paper's linear plant"
    if rig.ticks != 0 or rig.held or loop.k != 0:
        return "the loop or its twin has already run"
    if type(loop.controller) is not TwoDofController:
        return f"the controller is a {type(loop.controller).__name__}"
    if loop.monitor is not None or loop.rupture is not None:
        return "the loop has a limit monitor or a rupture detector"
    if type(loop.program) is not Program or any(type(s) not in (Hold, Ramp, Sine) for s in loop.program.segments):
        return "the force program has segments other than Hold, Ramp and Sine"
    if loop.ring.capacity < loop.n_ticks:
        return "the loop's ring is shorter than the test"
    return None


def run(loop: ClosedLoop, engine: Engine = "compiled") -> NDArray[np.float64]:
    """Run a whole test as fast as possible: the compiled kernel when asked and eligible, else `run_offline`."""
    if engine == "compiled" and ineligible_reason(loop) is None:
        return run_compiled(loop)
    return run_offline(loop)


def noise_sequence(params: TwinParams, n_reads: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(force [N], position [m]) sensor noise of the twin's first n_reads reads, drawn exactly as `SimulatedRig` draws it."""
    n_blocks = max(1, -(-n_reads // NOISE_BLOCK))
    raw = np.empty((n_blocks, 2, NOISE_BLOCK))
    rng = np.random.default_rng(params.seed)
    for block in raw:
        rng.standard_normal(out=block)
    s = params.sensors
    return raw[:, 0, :].ravel()[:n_reads] * s.force_noise_n, raw[:, 1, :].ravel()[:n_reads] * s.position_noise_m


def _program_arrays(program: Program) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], float]:
    """(kind per segment, 3 parameters per segment, segment starts [s], value after the end [N]) for the kernel.

    Hold: (force, −, −); Ramp: (start, end, duration); Sine: (mean, amplitude, 2π·f), the angular
    rate computed in the same order as `Sine.at` does.
    """
    segs = program.segments
    kind = np.empty(len(segs), np.int64)
    par = np.zeros((len(segs), 3))
    for i, s in enumerate(segs):
        if isinstance(s, Hold):
            kind[i], par[i, 0] = _HOLD, s.force_n
        elif isinstance(s, Ramp):
            kind[i], par[i] = _RAMP, (s.start_n, s.end_n, s.duration_s)
        else:
            kind[i], par[i] = _SINE, (s.mean_n, s.amplitude_n, 2.0 * math.pi * s.frequency_hz)
    return kind, par, np.asarray(program.starts, float), float(segs[-1].end_value())


def kernel_arguments(loop: ClosedLoop) -> tuple[Any, ...]:
    """The kernel's arguments for an eligible loop, all taken from its built objects (nothing is run)."""
    rig = loop.rig
    assert isinstance(rig, SimulatedRig) and isinstance(rig.plant, PaperPlant)
    ctrl = loop.controller
    assert isinstance(ctrl, TwoDofController)
    plant = rig.plant
    params = rig.params
    n = loop.n_ticks
    fn, xn = noise_sequence(params, n + 1)  # start() reads once before the first tick
    kind, par, starts, end_value = _program_arrays(loop.program)
    cols = np.array([COL[c] for c in _ROW], np.int64)
    return (
        n, float(loop.period_s),
        np.array(plant.coefficients), np.array(plant.state), float(plant.x_p_m), float(plant.force_n),
        float(plant.s0), float(plant.kc),
        fn, xn, float(params.sensors.force_lsb_n), float(params.sensors.position_lsb_m),
        float(rig.limits.x_min_m), float(rig.limits.x_max_m),
        _MODE[(ctrl.use_ff, ctrl.use_mec)], float(ctrl.pi.kp), float(ctrl.pi.ki_ts),
        np.array(ctrl.ff.coefficients), np.array(ctrl.estimator.coefficients), float(ctrl.x_min), float(ctrl.x_max),
        kind, par, starts, end_value,
        1.0 / loop.strain.kc_n_per_m, 1.0 / loop.strain.length_m,
        cols, np.empty((n, NCOL)),
    )


def run_compiled(loop: ClosedLoop) -> NDArray[np.float64]:
    """Rows of the whole test (n_ticks × NCOL, as `run_offline`) from the compiled kernel; the loop itself is not advanced."""
    reason = ineligible_reason(loop)
    if reason is not None:
        raise ValueError(f"the compiled kernel cannot run this loop: {reason}")
    args = kernel_arguments(loop)
    _kernel()(*args)
    out: NDArray[np.float64] = args[-1]
    return out


def compile_kernel() -> float:
    """Compile the kernel (or load it from numba's cache) now; returns the seconds it took (0 once loaded)."""
    if _kernel.cache_info().currsize:
        return 0.0
    t0 = time.perf_counter()
    _kernel()
    return time.perf_counter() - t0


@functools.cache
def _kernel() -> Callable[..., None]:
    """The jitted kernel, compiled for its one signature or loaded from numba's on-disk cache."""
    import numba

    # One signature for every call (int64 counts and modes, float64 scalars, C-contiguous arrays),
    # given up front: numba compiles it (or loads it from the cache) now and never another.
    a, a2, i = "float64[::1]", "float64[:, ::1]", "int64[::1]"
    sig = (
        f"void(int64, float64, {a}, {a}, float64, float64, float64, float64, {a}, {a}, "
        f"float64, float64, float64, float64, int64, float64, float64, {a}, {a}, float64, float64, "
        f"{i}, {a2}, {a}, float64, float64, float64, {i}, {a2})"
    )
    try:
        jit = numba.njit(sig, cache=True, nogil=True)(_closed_loop)
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        # No writable cache directory (in-tree __pycache__, NUMBA_CACHE_DIR or the user's cache):
        # compile in memory for this process.
        jit = numba.njit(sig, nogil=True)(_closed_loop)
    return jit


def _closed_loop(
    n: int, period_s: float, pc: _F, ps: _F, x_p_true: float, f_true: float, s0: float, kc: float,
    fn: _F, xn: _F, f_lsb: float, x_lsb: float, rig_x_min: float, rig_x_max: float,
    mode: int, kp: float, ki_ts: float, ffc: _F, estc: _F, x_min: float, x_max: float,
    seg_kind: _I, seg_par: _F, starts: _F, end_value: float,
    inv_kc: float, inv_l0: float, cols: _I, out: _F,
) -> None:
    """The whole test, tick by tick, in the operation order of ClosedLoop.tick and the objects it calls.

    Plant (PaperPlant.advance), sensors (SimulatedRig.read), travel clamp (SimulatedRig.command),
    controller (TwoDofController.step, Filter2.step, PI.step), program (Program.value), strain
    (ClosedLoop.tick); writes row k of `out` in the columns `cols` gives for `_ROW`.
    """
    p0, p1, p2, p3, p4, p5 = pc[0], pc[1], pc[2], pc[3], pc[4], pc[5]
    a0, a1, a2, a3, a4, a5 = pc[6], pc[7], pc[8], pc[9], pc[10], pc[11]
    b0, b1, b2, b3, b4, b5 = pc[12], pc[13], pc[14], pc[15], pc[16], pc[17]
    c0, c1, c2, c3, c4, c5 = pc[18], pc[19], pc[20], pc[21], pc[22], pc[23]
    q, qd, xe, ve, xx = ps[0], ps[1], ps[2], ps[3], ps[4]
    fa11, fa12, fa21, fa22, fb1, fb2, fc1, fc2, fd = (
        ffc[0], ffc[1], ffc[2], ffc[3], ffc[4], ffc[5], ffc[6], ffc[7], ffc[8])
    ea11, ea12, ea21, ea22, eb1, eb2, ec1, ec2, ed = (
        estc[0], estc[1], estc[2], estc[3], estc[4], estc[5], estc[6], estc[7], estc[8])
    k_seq, k_t, k_cmd, k_f, k_u, k_x, k_eps, k_ff, k_fb, k_cmp, k_late = (
        cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6], cols[7], cols[8], cols[9], cols[10])
    last_seg = seg_kind.shape[0] - 1
    duration = starts[last_seg + 1]

    # start(): the zero reference is the first read; the controller starts from rest.
    f0 = f_true + fn[0]
    if f_lsb > 0:
        f0 = np.floor(f0 / f_lsb + 0.5) * f_lsb
    x0 = x_p_true + xn[0]
    if x_lsb > 0:
        x0 = np.floor(x0 / x_lsb + 0.5) * x_lsb
    strain0 = x0 - f0 * inv_kc
    integral = 0.0
    g1 = g2 = h1 = h2 = 0.0
    f_cmp = 0.0
    held = x_p_true
    seg = 0

    for k in range(n):
        t = k * period_s
        # SimulatedRig.read: noise, then round to the nearest ADC step.
        f = f_true + fn[k + 1]
        if f_lsb > 0:
            f = np.floor(f / f_lsb + 0.5) * f_lsb
        x = x_p_true + xn[k + 1]
        if x_lsb > 0:
            x = np.floor(x / x_lsb + 0.5) * x_lsb
        strain = (x - f * inv_kc - strain0) * inv_l0

        # Program.value
        if t >= duration:
            f_cmd = end_value
        else:
            if t < starts[seg]:
                seg = 0
            while seg < last_seg and t >= starts[seg + 1]:
                seg += 1
            tau = t - starts[seg]
            kind = seg_kind[seg]
            if kind == 0:
                f_cmd = seg_par[seg, 0]
            elif kind == 1:
                dur = seg_par[seg, 2]
                if dur <= 0:
                    f_cmd = seg_par[seg, 1]
                else:
                    r = tau / dur
                    if r > 1.0:
                        r = 1.0
                    f_cmd = seg_par[seg, 0] + (seg_par[seg, 1] - seg_par[seg, 0]) * r
            else:
                f_cmd = seg_par[seg, 0] + seg_par[seg, 1] * math.sin(seg_par[seg, 2] * tau)

        # TwoDofController.step (eq. 4–10)
        if mode == 2:
            e_in = x - x0
            f_hat = ec1 * h1 + ec2 * h2 + ed * e_in
            h1, h2 = ea11 * h1 + ea12 * h2 + eb1 * e_in, ea21 * h1 + ea22 * h2 + eb2 * e_in
            f_cmp = f_hat - (f - f0)
            w = f_cmd - f0 + f_cmp
            x_ff = fc1 * g1 + fc2 * g2 + fd * w
            g1, g2 = fa11 * g1 + fa12 * g2 + fb1 * w, fa21 * g1 + fa22 * g2 + fb2 * w
        elif mode == 1:
            w = f_cmd - f0
            x_ff = fc1 * g1 + fc2 * g2 + fd * w
            g1, g2 = fa11 * g1 + fa12 * g2 + fb1 * w, fa21 * g1 + fa22 * g2 + fb2 * w
        else:
            x_ff = 0.0
        base = x0 + x_ff
        lo = x_min - base
        hi = x_max - base
        e = f_cmd - f
        candidate = integral + ki_ts * e
        u_pi = kp * e + candidate
        if u_pi > hi:
            if e <= 0.0:
                integral = candidate
            x_fb = hi
        elif u_pi < lo:
            if e >= 0.0:
                integral = candidate
            x_fb = lo
        else:
            integral = candidate
            x_fb = u_pi
        u = base + x_fb
        if u > x_max:
            u = x_max
        elif u < x_min:
            u = x_min

        # SimulatedRig.command: clamp to the travel (NaN holds the last command), then PaperPlant.advance.
        if u != u:
            cmd = held
        elif u < rig_x_min:
            cmd = rig_x_min
        elif u > rig_x_max:
            cmd = rig_x_max
        else:
            cmd = u
        held = cmd
        v = cmd - s0
        q1 = p0 * q + p1 * qd + p2 * v
        qd1 = p3 * q + p4 * qd + p5 * v
        xe1 = a0 * q + a1 * qd + a2 * xe + a3 * ve + a4 * xx + a5 * v
        ve1 = b0 * q + b1 * qd + b2 * xe + b3 * ve + b4 * xx + b5 * v
        xx1 = c0 * q + c1 * qd + c2 * xe + c3 * ve + c4 * xx + c5 * v
        q, qd, xe, ve, xx = q1, qd1, xe1, ve1, xx1
        x_p_true = q1 + s0
        f_true = kc * (q1 - xe1 - xx1)

        out[k, k_seq] = k
        out[k, k_t] = t
        out[k, k_cmd] = f_cmd
        out[k, k_f] = f
        out[k, k_u] = u
        out[k, k_x] = x
        out[k, k_eps] = strain
        out[k, k_ff] = x_ff
        out[k, k_fb] = x_fb
        out[k, k_cmp] = f_cmp
        out[k, k_late] = 0.0
