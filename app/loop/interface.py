"""What the rest of the console sees of its control loop, whichever form runs it.

`LoopThread` (the loop as a thread of the console) and `LoopProcess` (the console's side of the
loop in a process of its own) both satisfy `Loop`; the console builds one, starts it, and from
then on nothing asks which it is.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Protocol

from hardware import RigLimits

from .messages import Command, LoopEvent
from .ring import Ring
from .status import RigState


class RigInfo(Protocol):
    """What the console's other parts use of the rig: what it is, and what it reports (never read or command)."""

    backend: str
    period_s: float
    limits: RigLimits

    def describe(self) -> dict[str, Any]: ...


class Loop(Protocol):
    """The control loop as the console drives it: commands in, events out, a status block to read."""

    @property
    def ring(self) -> Ring:
        """Every tick the loop writes (shared memory for the process form)."""

    events: deque[LoopEvent]
    """What the loop reports, in order; the console's recorder pops them."""
    period_s: float
    epoch_ns: int
    """Tick k is due at epoch_ns + k·period on CLOCK_MONOTONIC."""
    priority: dict[str, Any]
    """Whether real-time scheduling was granted, and what."""

    def submit(self, command: Command) -> None:
        """Queue a command; the loop takes it at its next tick."""

    def wait_ready(self, timeout: float = ...) -> bool:
        """Wait until the loop ticks (it has read the rig once)."""

    def is_alive(self) -> bool: ...

    def shutdown(self, timeout: float = ...) -> None:
        """Stop the loop; the rig is left holding."""

    def trip(self, reason: str) -> None:
        """From the watchdog: end any run as failed and stay in FAULT."""

    @property
    def state(self) -> RigState: ...

    @property
    def active_run_id(self) -> int | None: ...

    @property
    def active_k(self) -> int:
        """Ticks the active run has done so far."""

    @property
    def ticks(self) -> int: ...

    @property
    def heartbeat_ns(self) -> int: ...

    @property
    def latest(self) -> tuple[float, float]:
        """(force [N], piezo position [m]) read while no test runs."""

    @property
    def pending_commands(self) -> int:
        """Commands submitted that the loop has not taken yet."""
