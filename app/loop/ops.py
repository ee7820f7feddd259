"""The rig's operations between runs, done by the loop itself, one tick at a time.

Each operation is a small state machine the loop thread steps in its idle ticks: it gets the
tick's reading (force already tared [N], position [m]) and the piezo command it held, and
returns the command for this tick. It never blocks, waits or allocates beyond floats; when
`done` it leaves `status` ("done", "refused", "limit"), a `reason` and `result` (SI figures)
for the loop's `OP_ENDED` event. Built when the loop takes the command (one small object),
never inside a tick.

    MoveOp       jog and return: to a target at a bounded speed, stopping at a force bound
    UnloadOp     the force to a target under integral force control at a bounded rate, then hold
    TareOp       the mean force of N ticks at rest: the new zero
    FindSlackOp  back off, approach until the averaged force rises above the noise, back off again
"""

from __future__ import annotations

import math
from typing import Any

from .messages import FindSlack, Move, Tare, Unload


class RigOp:
    """What the loop needs of an operation."""

    name = "op"

    def __init__(self) -> None:
        self.done = False
        self.status = "done"
        self.reason: str | None = None
        self.result: dict[str, Any] = {}

    def tick(self, f: float, x: float, hold: float) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def _end(self, status: str = "done", reason: str | None = None) -> None:
        self.done = True
        self.status = status
        self.reason = reason


def _toward(x: float, target: float, step: float) -> float:
    if abs(target - x) <= step:
        return target
    return x + step if target > x else x - step


class MoveOp(RigOp):
    """The piezo to `target_m` (clamped to the travel) at `rate_m_per_s`; stops where it is if |f| passes the bound."""

    def __init__(self, cmd: Move, period_s: float, x_min_m: float, x_max_m: float, start_m: float) -> None:
        super().__init__()
        self.name = cmd.op
        clamped = min(max(cmd.target_m, x_min_m), x_max_m)
        self.target = clamped
        self.step = cmd.rate_m_per_s * period_s
        self.force_max = cmd.force_max_n
        self.result = {"from_m": start_m, "target_m": clamped, "requested_m": cmd.target_m,
                       "clamped": clamped != cmd.target_m}

    def tick(self, f: float, x: float, hold: float) -> float:
        if abs(f) > self.force_max:
            self.result["x_p_m"] = hold
            self.result["force_n"] = f
            self._end("limit", f"stopped: |force| {abs(f) * 1e6:.3f} µN above the bound {self.force_max * 1e6:.3f} µN")
            return hold
        nxt = _toward(hold, self.target, self.step)
        if nxt == self.target:
            self.result["x_p_m"] = nxt
            self.result["force_n"] = f
            self._end("done", "stopped at the travel limit" if self.result["clamped"] else None)
        return nxt


class UnloadOp(RigOp):
    """Integral force control to `target_n`: the setpoint ramps from the present force at `rate_n_per_s`, the piezo
    moves by gain·error a tick, at most `speed_m_per_s`. Settled when the mean of the last `settle_ticks` readings is
    within `tolerance_n` of the target after the ramp; the piezo then holds there."""

    name = "unload"

    def __init__(self, cmd: Unload, period_s: float, f0: float) -> None:
        super().__init__()
        self.target = cmd.target_n
        self.sp = f0
        self.dsp = cmd.rate_n_per_s * period_s
        self.gain = cmd.gain_m_per_n
        self.dx = cmd.speed_m_per_s * period_s
        self.tol = cmd.tolerance_n
        self.n = cmd.settle_ticks
        self.left = cmd.timeout_ticks
        self.force_max = cmd.force_max_n
        self._sum = 0.0
        self._count = 0
        self.ticks = 0
        self.result = {"from_n": f0, "target_n": cmd.target_n}

    def tick(self, f: float, x: float, hold: float) -> float:
        self.ticks += 1
        if abs(f) > self.force_max:
            self._finish(hold, f, "limit", f"stopped: |force| {abs(f) * 1e6:.3f} µN above the bound "
                         f"{self.force_max * 1e6:.3f} µN")
            return hold
        self.sp = _toward(self.sp, self.target, self.dsp)
        u = self.gain * (self.sp - f)
        dx = self.dx
        nxt = hold + (dx if u > dx else -dx if u < -dx else u)
        if self.sp == self.target:
            self._sum += f
            self._count += 1
            if self._count >= self.n:
                mean = self._sum / self._count
                if abs(mean - self.target) <= self.tol:
                    self._finish(nxt, mean, "done", None)
                    return nxt
                self._sum = 0.0
                self._count = 0
        self.left -= 1
        if self.left <= 0:
            self._finish(nxt, f, "failed", f"the force did not settle within {self.tol * 1e6:.3f} µN of "
                         f"{self.target * 1e6:.3f} µN in time; the piezo holds where it is")
        return nxt

    def _finish(self, x: float, f: float, status: str, reason: str | None) -> None:
        self.result.update({"x_p_m": x, "force_n": f, "ticks": self.ticks})
        self._end(status, reason)


class TareOp(RigOp):
    """The mean of `n_ticks` readings with the piezo held: the new zero, if the signal was at rest.

    At rest: the readings' standard deviation ≤ `max_std_n`, the means of the two halves differ by
    ≤ `max_drift_n`, and |mean| ≤ `max_offset_n` (larger is a loaded fibril, not an offset)."""

    name = "tare"

    def __init__(self, cmd: Tare, offset_n: float) -> None:
        super().__init__()
        self.cmd = cmd
        self.offset = offset_n
        self.half = cmd.n_ticks // 2
        self.k = 0
        self.ref = math.nan
        self.s1 = self.s2 = self.sq = 0.0

    def tick(self, f: float, x: float, hold: float) -> float:
        if self.k == 0:
            self.ref = f  # sums about the first reading: no cancellation
        d = f - self.ref
        if self.k < self.half:
            self.s1 += d
        else:
            self.s2 += d
        self.sq += d * d
        self.k += 1
        n = self.cmd.n_ticks
        if self.k >= n:
            mean_d = (self.s1 + self.s2) / n
            std = math.sqrt(max(0.0, self.sq / n - mean_d * mean_d) * n / (n - 1))
            drift = self.s2 / (n - self.half) - self.s1 / self.half
            mean = self.ref + mean_d
            c = self.cmd
            self.result = {"mean_n": mean, "std_n": std, "drift_n": drift, "n_ticks": n,
                           "previous_offset_n": self.offset, "max_std_n": c.max_std_n, "max_drift_n": c.max_drift_n,
                           "max_offset_n": c.max_offset_n}
            # A loaded fibril first: it also creeps (drifts), and "unload first" is what the operator needs to hear.
            if abs(mean) > c.max_offset_n:
                self._end("refused", f"the force reads {mean * 1e6:.4f} µN, more than {c.max_offset_n * 1e6:.4f} µN "
                          "from zero: the fibril looks loaded; unload (or find slack) before taring")
            elif std > c.max_std_n:
                self._end("refused", f"not at rest: the force's standard deviation over {n} ticks is "
                          f"{std * 1e6:.4f} µN, above {c.max_std_n * 1e6:.4f} µN")
            elif abs(drift) > c.max_drift_n:
                self._end("refused", f"not at rest: the force drifted {drift * 1e6:.4f} µN between the halves of "
                          f"{n} ticks, more than {c.max_drift_n * 1e6:.4f} µN")
            else:
                self.result["offset_n"] = self.offset + mean
                self._end("done")
        return hold


class FindSlackOp(RigOp):
    """Back off `backoff_m`, measure the force's baseline and noise over `baseline_ticks` there, approach at
    `speed_m_per_s` until the mean of the last `window_ticks` readings passes baseline + k·σ/√window, then back off
    again by `backoff_m`.

    `result` gives the bracket: the last position where that mean was within 1·σ/√window of the baseline and the
    crossing, both less the window's lag (half a window at the approach speed). The slack is reported at its quiet
    end, with the bracket's width (plus the lag) as its uncertainty: on a fibril's toe the force's first nanonewtons
    rise before the averaged force shows them, so the slack lies at or just below that end."""

    name = "find_slack"

    BACKOFF, BASELINE, APPROACH, RETREAT = range(4)

    def __init__(self, cmd: FindSlack, period_s: float, x_min_m: float, x_max_m: float, start_m: float,
                 ring_size: int) -> None:
        super().__init__()
        self.cmd = cmd
        self.x_min, self.x_max = x_min_m, x_max_m
        self.step = cmd.speed_m_per_s * period_s
        self.start = start_m
        self.phase = self.BACKOFF
        self.target = max(x_min_m, start_m - cmd.backoff_m)
        self.n = 0
        self.s = self.sq = 0.0
        self.ref = math.nan
        self.base = self.sigma = 0.0
        self.win = [0.0] * ring_size  # allocated here, when the loop takes the command
        self.wi = 0
        self.wsum = 0.0
        self.wn = 0
        self.x_quiet = math.nan
        self.lag = 0.5 * cmd.window_ticks * self.step
        self.travel_end = min(x_max_m, start_m + cmd.max_travel_m)
        self.result = {"start_m": start_m}

    def tick(self, f: float, x: float, hold: float) -> float:
        c = self.cmd
        if self.phase == self.BACKOFF:
            nxt = _toward(hold, self.target, self.step * 4)
            if nxt == self.target:
                self.phase = self.BASELINE
            return nxt
        if self.phase == self.BASELINE:
            if self.n == 0:
                self.ref = f
            d = f - self.ref
            self.s += d
            self.sq += d * d
            self.n += 1
            if self.n >= c.baseline_ticks:
                n = self.n
                mean = self.s / n
                self.base = self.ref + mean
                self.sigma = math.sqrt(max(0.0, self.sq / n - mean * mean) * n / (n - 1))
                self.threshold = self.base + max(c.k_sigma * self.sigma / math.sqrt(c.window_ticks), c.min_threshold_n)
                self.quiet = self.base + self.sigma / math.sqrt(c.window_ticks)
                self.x_quiet = hold
                self.phase = self.APPROACH
            return hold
        if self.phase == self.APPROACH:
            win = self.win
            i = self.wi
            self.wsum += f - win[i]
            win[i] = f
            self.wi = (i + 1) % c.window_ticks
            if self.wn < c.window_ticks:
                self.wn += 1
                return hold + self.step
            mean = self.wsum / c.window_ticks
            if mean <= self.quiet:
                self.x_quiet = x
            if mean > self.threshold:
                lo, hi = self.x_quiet - self.lag, x - self.lag
                self.result.update({"x_quiet_m": lo, "x_cross_m": hi, "slack_m": lo,
                                    "uncertainty_m": (hi - lo) + self.lag, "baseline_n": self.base,
                                    "sigma_n": self.sigma, "threshold_n": self.threshold, "force_n": mean})
                self.phase = self.RETREAT
                self.target = max(self.x_min, hold - c.backoff_m)
                return hold
            if hold >= self.travel_end:
                self.result.update({"baseline_n": self.base, "sigma_n": self.sigma, "x_p_m": hold})
                self._end("failed", f"no force above the noise ({(self.threshold - self.base) * 1e6:.4f} µN over the "
                          f"baseline) within {c.max_travel_m * 1e6:.1f} µm of approach; the piezo holds there")
                return hold
            return min(hold + self.step, self.travel_end)
        nxt = _toward(hold, self.target, self.step * 4)
        if nxt == self.target:
            self.result["x_p_m"] = nxt
            self._end("done")
        return nxt
