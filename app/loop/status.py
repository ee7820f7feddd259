"""The block the loop publishes every tick: a named layout of 8-byte slots, in own or shared memory.

One writer (the loop); every field is one aligned 8-byte store, so a reader in another thread or
process never sees half a value. The layout is a `ctypes.Structure` over the buffer, so the
console and the loop's process read the same bytes by the same names.
"""

from __future__ import annotations

import ctypes
from enum import Enum


class RigState(str, Enum):
    """What the rig is doing."""

    IDLE = "idle"
    RUNNING = "running"
    RETRACTING = "retracting"
    ESTOPPED = "estopped"
    FAULT = "fault"
    JOGGING = "jogging"
    RETURNING = "returning"
    UNLOADING = "unloading"
    TARING = "taring"
    FINDING_SLACK = "finding_slack"


STATES: tuple[RigState, ...] = tuple(RigState)
"""A rig state's code in the status block is its index here."""

NO_RUN = -1
"""`active_run_id` while no run is active."""


class StatusLayout(ctypes.Structure):
    """The fields of the status block, in order (64 bytes)."""

    _fields_ = [
        ("heartbeat_ns", ctypes.c_int64),  # CLOCK_MONOTONIC at the start of the last tick
        ("ticks", ctypes.c_int64),  # ticks done since the loop started
        ("state", ctypes.c_int64),  # index into STATES
        ("active_run_id", ctypes.c_int64),  # NO_RUN: none
        ("active_k", ctypes.c_int64),  # ticks the active run has done
        ("latest_force_n", ctypes.c_double),  # the force the loop read last, in a run or not [N]
        ("latest_x_p_m", ctypes.c_double),  # the piezo position the loop read last [m]
        ("commands_taken", ctypes.c_int64),  # commands the loop has taken from its queue
    ]


class LoopStatus:
    """The status block: `fields` is the writer's and the readers' view; the properties read it typed."""

    SIZE = ctypes.sizeof(StatusLayout)

    def __init__(self, buffer: memoryview | None = None) -> None:
        raw = bytearray(self.SIZE) if buffer is None else buffer.cast("B")
        if len(raw) != self.SIZE:
            raise ValueError(f"a loop status block is {self.SIZE} bytes")
        self.fields = StatusLayout.from_buffer(raw)

    def init(self) -> None:
        """Zero everything (no run, idle, nothing read yet); only the writer calls this."""
        f = self.fields
        f.heartbeat_ns = f.ticks = f.state = f.active_k = f.commands_taken = 0
        f.active_run_id = NO_RUN
        f.latest_force_n = f.latest_x_p_m = float("nan")

    @property
    def heartbeat_ns(self) -> int:
        return int(self.fields.heartbeat_ns)

    @property
    def ticks(self) -> int:
        return int(self.fields.ticks)

    @property
    def state(self) -> RigState:
        return STATES[int(self.fields.state)]

    @property
    def active_run_id(self) -> int | None:
        v = int(self.fields.active_run_id)
        return None if v == NO_RUN else v

    @property
    def active_k(self) -> int:
        return int(self.fields.active_k)

    @property
    def latest(self) -> tuple[float, float]:
        """(force [N], piezo position [m]) the loop read last, in a run or not."""
        return float(self.fields.latest_force_n), float(self.fields.latest_x_p_m)

    @property
    def commands_taken(self) -> int:
        return int(self.fields.commands_taken)


class StatusReadings:
    """What any form of the loop shows of its `status` block (the loop thread itself, or a process's parent side)."""

    status: LoopStatus

    @property
    def heartbeat_ns(self) -> int:
        return self.status.heartbeat_ns

    @property
    def ticks(self) -> int:
        return self.status.ticks

    @property
    def latest(self) -> tuple[float, float]:
        return self.status.latest

    @property
    def active_k(self) -> int:
        """Ticks the active run has done so far."""
        return self.status.active_k
