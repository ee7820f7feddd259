"""Watchdog: if the loop stalls during a run, stop commanding the rig and fail the run."""

from __future__ import annotations

import threading
import time
from typing import Protocol

from .clock import ScaledClock
from .status import RigState


class Watched(Protocol):
    """What the watchdog needs of a loop (the loop thread, or the loop's process seen from the console)."""

    @property
    def state(self) -> RigState: ...

    @property
    def heartbeat_ns(self) -> int: ...

    def trip(self, reason: str) -> None: ...


class Watchdog(threading.Thread):
    """Polls the loop's heartbeat; past `deadline_s` without a tick during a run it trips once.

    Tripping stops the rig and asks the loop to end the run as failed (`trip`); the rig then needs
    an explicit re-arm. For the loop thread, `rig.stop()` is called from this thread, so the piezo
    holds whatever the loop is stuck in; for the loop's process the watchdog runs in the console
    and sends the fault, which the loop takes before it commands the rig again.
    """

    def __init__(self, loop: Watched, deadline_s: float = 0.02, poll_s: float = 0.002,
                 clock: ScaledClock | None = None) -> None:
        """`clock`: the loop's virtual clock when it runs faster than real time (its heartbeat is in that time)."""
        super().__init__(name="fibril-watchdog", daemon=True)
        self.loop = loop
        self.clock = clock
        self.deadline_ns = int(deadline_s * 1e9)
        self.poll_s = poll_s
        self.trips = 0
        self._stop_event = threading.Event()

    def run(self) -> None:
        loop = self.loop
        armed = True
        while not self._stop_event.wait(self.poll_s):
            if loop.state is not RigState.RUNNING:
                armed = True
                continue
            beat = loop.heartbeat_ns
            stalled_ns = time.monotonic_ns() - (beat if self.clock is None or not beat else self.clock.host_ns(beat))
            if armed and loop.heartbeat_ns and stalled_ns > self.deadline_ns:
                armed = False
                self.trips += 1
                loop.trip(f"watchdog: the control loop stalled for {stalled_ns / 1e6:.1f} ms "
                          f"(limit {self.deadline_ns / 1e6:.0f} ms); the rig stopped commanding")

    def shutdown(self) -> None:
        self._stop_event.set()
        if self.is_alive():
            self.join(1.0)
