"""Where a DAQ's sample clock edges fall on the host's clock, from the times reads returned on them.

A hardware-timed read returns some wake-up latency after its clock edge. The host never sees the
edge itself, and the device's crystal runs tens of ppm off the host's, so an edge k·T after the
first on the host's clock drifts away from the real one by 50 µs per second at 50 ppm. The tracker
estimates the edges at the device's own rate instead: the mean spacing of returns since its anchor
(exact in the long run, whatever the offset), following the lower envelope of the return times
(an edge cannot come after the read that waited for it), with a slow pull towards the returns so an
error in the rate cannot accumulate. The lateness it reports is each read's latency above the
lowest seen recently; it does not grow with the clock offset.
"""

from __future__ import annotations

RATE_AFTER_EDGES = 1000
"""Edges counted before the measured mean spacing replaces the nominal period."""
PULL = 1e-3
"""Share of each tick's lateness the estimate moves towards the return time (a time constant of 1000 ticks)."""


class EdgeTracker:
    """Host-clock estimate of a hardware sample clock's edges [ns]."""

    def __init__(self, period_s: float) -> None:
        self.nominal_ns = period_s * 1e9
        self.reset()

    def reset(self) -> None:
        """Forget the clock (after the device restarted its tasks): the next return anchors it again."""
        self._anchor_ns: int | None = None
        self._edges = 0
        self._edge = 0.0  # estimated edge of the last read, relative to the anchor [ns]
        self.period_ns = self.nominal_ns
        """The device clock's period as measured on the host's clock [ns]."""

    def update(self, t_ns: int, edges: int = 1) -> float:
        """Lateness [s] of a read that returned at t_ns (host clock), `edges` clock edges after the previous read,
        against the edge it was due at: the first after the previous read's (so a read that missed two
        sample clocks is two periods later than one that missed none)."""
        anchor = self._anchor_ns
        if anchor is None:
            self._anchor_ns = t_ns
            self._edge = 0.0
            return 0.0
        t = float(t_ns - anchor)
        self._edges += edges
        if self._edges >= RATE_AFTER_EDGES:
            self.period_ns = t / self._edges
        due = self._edge + self.period_ns
        edge = due + (edges - 1) * self.period_ns  # the edge of the sample read
        after = t - edge
        if after < 0.0:
            edge, after = t, 0.0
        else:
            edge += PULL * after
        self._edge = edge
        return max(t - due, after) * 1e-9
