"""The loop's clock: the host's CLOCK_MONOTONIC, or a virtual one that runs `scale` times faster (the twin only).

`ScaledClock(scale, origin_ns)` reads `origin + (monotonic − origin) · scale` and sleeps 1/scale of
what it is asked, so a loop paced by it runs its ticks on the same absolute deadlines, each period
of virtual time taking period/scale of the host's. It is a function of CLOCK_MONOTONIC alone, so
the console and the loop's process, given the same origin, read the same virtual time.
"""

from __future__ import annotations

import time


class ScaledClock:
    """Virtual time [ns] running `scale` times as fast as CLOCK_MONOTONIC from `origin_ns` on."""

    def __init__(self, scale: float, origin_ns: int | None = None) -> None:
        if not scale >= 1.0:
            raise ValueError(f"a time scale below 1 ({scale}) would slow the loop down")
        self.scale = float(scale)
        self.origin_ns = time.monotonic_ns() if origin_ns is None else int(origin_ns)

    def now_ns(self) -> int:
        """Virtual time [ns]."""
        return self.origin_ns + int((time.monotonic_ns() - self.origin_ns) * self.scale)

    def sleep(self, seconds: float) -> None:
        """Sleep `seconds` of virtual time."""
        time.sleep(seconds / self.scale)

    def host_ns(self, virtual_ns: int) -> int:
        """The CLOCK_MONOTONIC time [ns] when the virtual clock reads `virtual_ns`."""
        return self.origin_ns + int((virtual_ns - self.origin_ns) / self.scale)
