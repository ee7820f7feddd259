"""Round-trip time of a rig's link, tick by tick: a fixed ring of durations and its statistics."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from .rig import RigError


class LinkStats(BaseModel):
    """Link time per tick over the recent ticks [s]."""

    model_config = ConfigDict(frozen=True)

    ticks: int = Field(..., description="ticks measured")
    median_s: float = Field(..., description="median link time per tick [s]")
    p99_s: float = Field(..., description="99th percentile link time per tick [s]")
    max_s: float = Field(..., description="longest link time per tick [s]")

    def fastest_period_s(self, budget: float) -> float:
        """The shortest loop period whose `budget` share this link's p99 tick fits in [s]."""
        return self.p99_s / budget

    def text(self) -> str:
        """Human-readable figures in ms."""
        return (
            f"{self.median_s * 1e3:.3f} ms median, {self.p99_s * 1e3:.3f} ms p99, "
            f"{self.max_s * 1e3:.3f} ms max over {self.ticks} ticks"
        )


class LinkTimer:
    """Keeps the last `capacity` per-tick link times [s] without allocating per tick."""

    def __init__(self, capacity: int = 4096) -> None:
        self._data = np.zeros(capacity)
        self._n = 0
        self.last_s = 0.0

    def add(self, seconds: float) -> None:
        """Record one tick's link time [s]."""
        self._data[self._n % self._data.size] = seconds
        self._n += 1
        self.last_s = seconds

    def reset(self) -> None:
        self._n = 0
        self.last_s = 0.0

    @property
    def count(self) -> int:
        """Ticks recorded since the last reset."""
        return self._n

    def stats(self) -> LinkStats | None:
        """Statistics of the recorded ticks (None before the first)."""
        n = min(self._n, self._data.size)
        if n == 0:
            return None
        d = self._data[:n]
        return LinkStats(
            ticks=n,
            median_s=float(np.median(d)),
            p99_s=float(np.percentile(d, 99)),
            max_s=float(d.max()),
        )


def require_fast_link(stats: LinkStats, period_s: float, budget: float, what: str) -> None:
    """Raise RigError unless the p99 link time fits in budget × period_s."""
    allowed = budget * period_s
    if stats.p99_s > allowed:
        raise RigError(
            f"{what} is too slow for a {1.0 / period_s:.0f} Hz loop: one tick takes {stats.text()}, "
            f"but the loop allows {allowed * 1e3:.3f} ms ({budget:.0%} of the {period_s * 1e3:.3f} ms period); "
            f"this link keeps up with a period of {stats.fastest_period_s(budget) * 1e3:.3f} ms or longer "
            f"({1.0 / stats.fastest_period_s(budget):.0f} Hz or slower). "
            "Use a faster link (TCP/IP rather than USB or RS-232), a longer loop period, or a DAQ backend."
        )


@runtime_checkable
class LinkChecking(Protocol):
    """A rig whose link to its controller can be timed at a loop rate (`fibril rig check`)."""

    link_check: LinkStats | None
    """The figures of the last check (also kept when it failed)."""

    def check_link(self, period_s: float | None = None, ticks: int | None = None) -> LinkStats:
        """Run `ticks` hold ticks at `period_s`; RigError if the link cannot keep that rate."""
