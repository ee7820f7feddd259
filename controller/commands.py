"""Force-command generators: a test is a program of typed segments evaluated tick by tick.

A segment is a hold, a linear ramp or a sinusoid. `step`, `creep`, `sine` and `ramp` build the
usual programs from them. A program answers `value(t)` [N] for the force command and
`phase(t)` for the name of the segment the test is in; `values(t)` does the same on an array.
Calls to `value` with non-decreasing t (as the loop makes them) cost O(1).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Hold:
    """Hold `force_n` for `duration_s`."""

    force_n: float
    duration_s: float
    name: str = "hold"

    def at(self, tau: float) -> float:
        return self.force_n

    def end_value(self) -> float:
        return self.force_n


@dataclass(frozen=True)
class Ramp:
    """Go linearly from `start_n` to `end_n` in `duration_s`."""

    start_n: float
    end_n: float
    duration_s: float
    name: str = "ramp"

    def at(self, tau: float) -> float:
        if self.duration_s <= 0:
            return self.end_n
        return self.start_n + (self.end_n - self.start_n) * min(tau / self.duration_s, 1.0)

    def end_value(self) -> float:
        return self.end_n


@dataclass(frozen=True)
class Sine:
    """`mean_n + amplitude_n·sin(2π f τ)` for a whole number of cycles (starts and ends at the mean)."""

    mean_n: float
    amplitude_n: float
    frequency_hz: float
    cycles: int
    name: str = "sine"

    @property
    def duration_s(self) -> float:
        return self.cycles / self.frequency_hz

    def at(self, tau: float) -> float:
        return self.mean_n + self.amplitude_n * math.sin(2.0 * math.pi * self.frequency_hz * tau)

    def end_value(self) -> float:
        return self.mean_n


Segment = Hold | Ramp | Sine


class Program:
    """A force command made of consecutive segments; after the last one it holds its end value."""

    def __init__(self, segments: Sequence[Segment]) -> None:
        if not segments:
            raise ValueError("a program needs at least one segment")
        for s in segments:
            if not s.duration_s >= 0 or not math.isfinite(s.duration_s):
                raise ValueError(f"segment {s.name!r} has an invalid duration {s.duration_s}")
        self.segments = tuple(segments)
        starts = [0.0]
        for s in self.segments:
            starts.append(starts[-1] + s.duration_s)
        self.starts = tuple(starts)
        self.duration_s = starts[-1]
        self._i = 0
        # The loop's cursor for `value`: the running segment's [lo, hi), its `at` and, for a
        # hold, its constant value. Empty until the first call.
        self._lo = math.inf
        self._hi = -math.inf
        self._at: Callable[[float], float] = self.segments[0].at
        self._const: float | None = None

    def _index(self, t: float) -> int:
        i = self._i
        starts = self.starts
        if t < starts[i]:
            i = 0
        last = len(self.segments) - 1
        while i < last and t >= starts[i + 1]:
            i += 1
        self._i = i
        return i

    def value(self, t_s: float) -> float:
        """Force command [N] at time t_s since the start of the test."""
        lo = self._lo
        if lo <= t_s < self._hi:
            c = self._const
            return c if c is not None else self._at(t_s - lo)
        return self._seek(t_s)

    def _seek(self, t_s: float) -> float:
        """`value` outside the cached segment: find the segment, cache it, evaluate."""
        i = self._index(t_s)
        seg = self.segments[i]
        if t_s >= self.duration_s:
            self._lo, self._hi, self._const = self.duration_s, math.inf, seg.end_value()
            return self._const
        lo = self.starts[i]
        if t_s >= lo:
            self._lo, self._hi, self._at = lo, self.starts[i + 1], seg.at
            self._const = seg.force_n if isinstance(seg, Hold) else None
        return seg.at(t_s - lo)

    def phase_index(self, t_s: float) -> int:
        """Index of the segment running at t_s (len(segments) once ended); does not move the cursor."""
        if t_s >= self.duration_s:
            return len(self.segments)
        return max(0, bisect.bisect_right(self.starts, t_s) - 1)

    def phase(self, t_s: float) -> str:
        """Name of the segment running at t_s ("done" once the program has ended); safe from any thread."""
        i = self.phase_index(t_s)
        return "done" if i >= len(self.segments) else self.segments[i].name

    def values(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Force command [N] on an array of times (any order)."""
        t = np.asarray(t_s, float)
        out = np.empty_like(t)
        idx = np.searchsorted(np.asarray(self.starts[1:-1]), t, side="right")
        for i, seg in enumerate(self.segments):
            sel = idx == i
            if np.any(sel):
                tau = t[sel] - self.starts[i]
                out[sel] = _vector_at(seg, tau)
        out[t >= self.duration_s] = self.segments[-1].end_value()
        return out


def _vector_at(seg: Segment, tau: NDArray[np.float64]) -> NDArray[np.float64]:
    if isinstance(seg, Hold):
        return np.full_like(tau, seg.force_n)
    if isinstance(seg, Ramp):
        if seg.duration_s <= 0:
            return np.full_like(tau, seg.end_n)
        return seg.start_n + (seg.end_n - seg.start_n) * np.minimum(tau / seg.duration_s, 1.0)
    return seg.mean_n + seg.amplitude_n * np.sin(2.0 * np.pi * seg.frequency_hz * tau)


def step(preload_n: float, step_n: float, step_at_s: float, duration_s: float) -> Program:
    """The paper's experiment: hold a preload, step by `step_n` at `step_at_s`, hold to the end."""
    if not 0 <= step_at_s <= duration_s:
        raise ValueError("step_at_s must lie within the test")
    return Program([
        Hold(preload_n, step_at_s, "preload"),
        Hold(preload_n + step_n, duration_s - step_at_s, "step hold"),
    ])


def creep(
    preload_n: float,
    preload_s: float,
    hold_n: float,
    ramp_s: float,
    hold_s: float,
    recovery_s: float = 0.0,
    release_s: float | None = None,
) -> Program:
    """Preload, a fast ramp to the hold force, a long hold, then optionally release to the preload and recover."""
    segs: list[Segment] = [
        Hold(preload_n, preload_s, "preload"),
        Ramp(preload_n, hold_n, ramp_s, "load"),
        Hold(hold_n, hold_s, "creep hold"),
    ]
    if recovery_s > 0:
        segs.append(Ramp(hold_n, preload_n, ramp_s if release_s is None else release_s, "release"))
        segs.append(Hold(preload_n, recovery_s, "recovery"))
    return Program(segs)


def sine(
    mean_n: float,
    amplitude_n: float,
    frequencies_hz: Sequence[float],
    cycles: int | Sequence[int],
    preload_s: float = 0.0,
    rest_s: float = 0.0,
) -> Program:
    """Sinusoidal force about a mean (DMA): each frequency for a whole number of cycles, rests at the mean between."""
    counts = [cycles] * len(frequencies_hz) if isinstance(cycles, int) else list(cycles)
    if len(counts) != len(frequencies_hz):
        raise ValueError("one cycle count per frequency")
    segs: list[Segment] = []
    if preload_s > 0:
        segs.append(Hold(mean_n, preload_s, "preload"))
    for i, (f, n) in enumerate(zip(frequencies_hz, counts)):
        if i and rest_s > 0:
            segs.append(Hold(mean_n, rest_s, "rest"))
        segs.append(Sine(mean_n, amplitude_n, f, n, f"sine {f:g} Hz"))
    return Program(segs)


def ramp(start_n: float, rate_n_per_s: float, end_n: float, preload_s: float = 0.0) -> Program:
    """Hold `start_n`, then ramp at `rate_n_per_s` to `end_n` (for a ramp to rupture, `end_n` is the ceiling)."""
    if rate_n_per_s <= 0:
        raise ValueError("rate_n_per_s must be positive")
    segs: list[Segment] = []
    if preload_s > 0:
        segs.append(Hold(start_n, preload_s, "preload"))
    segs.append(Ramp(start_n, end_n, abs(end_n - start_n) / rate_n_per_s, "ramp"))
    return Program(segs)
