"""The per-tick record and the preallocated ring buffer the loop writes it into.

Each tick is one row of float64 columns (SI units). The ring is a flat `array('d')` written by
exactly one thread (the loop), one row per `pack_row` call, no allocation; readers take numpy
views of it by sequence number. The writer publishes `head` (ticks written) after the row is
complete, so a reader never sees a half-written row.
"""

from __future__ import annotations

import struct
from array import array

import numpy as np
from numpy.typing import NDArray

COLUMNS: tuple[str, ...] = (
    "seq", "t_s", "f_cmd_n", "f_n", "x_p_cmd_m", "x_p_m", "strain", "x_ff_m", "x_fb_m", "f_cmp_n", "late_s",
)
"""Column names of a tick row, SI units ("strain" is dimensionless, "late_s" the tick's lateness)."""

NCOL = len(COLUMNS)
COL = {name: i for i, name in enumerate(COLUMNS)}

DISPLAY_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("seq", "seq", 1.0),
    ("t_s", "t_s", 1.0),
    ("f_cmd_uN", "f_cmd_n", 1e6),
    ("f_uN", "f_n", 1e6),
    ("x_p_cmd_um", "x_p_cmd_m", 1e6),
    ("x_p_um", "x_p_m", 1e6),
    ("strain", "strain", 1.0),
    ("x_ff_um", "x_ff_m", 1e6),
    ("x_fb_um", "x_fb_m", 1e6),
    ("f_cmp_uN", "f_cmp_n", 1e6),
    ("late_us", "late_s", 1e6),
)
"""(display name, tick column, scale from SI) of every column where ticks leave the console (exports, live frames)."""

pack_row = struct.Struct(f"{NCOL}d").pack_into
"""pack_row(ring.data, byte_offset, *row): write one row in a single call (native float64, as `array('d')`)."""


class Ring:
    """Single-writer ring of tick rows; `head` counts every row ever written."""

    def __init__(self, capacity: int, rows: memoryview | None = None) -> None:
        """A ring of `capacity` rows, in its own memory or over `rows` (a writable buffer of capacity × NCOL doubles)."""
        if capacity < 1:
            raise ValueError("capacity must be positive")
        self.capacity = capacity
        self.data: array[float] | memoryview = array("d", bytes(8 * NCOL * capacity)) if rows is None else rows
        if len(memoryview(self.data).cast("B")) != ring_bytes(capacity):
            raise ValueError(f"a ring of {capacity} rows needs {ring_bytes(capacity)} bytes")
        self._view = np.frombuffer(self.data, dtype=np.float64).reshape(capacity, NCOL)
        if not isinstance(getattr(type(self), "head", None), property):
            self.head = 0  # a shared ring keeps its head in the shared buffer (and never resets it on attach)

    def reset(self) -> None:
        self.head = 0

    def rows(self, start: int, stop: int) -> NDArray[np.float64]:
        """Copy of rows start..stop−1 (by sequence number); raises if they were overwritten."""
        stop = min(stop, self.head)
        if start < max(0, self.head - self.capacity):
            raise OverflowError(f"ticks from {start} were overwritten (head {self.head}, capacity {self.capacity})")
        if start >= stop:
            return np.empty((0, NCOL))
        a, b = start % self.capacity, stop % self.capacity
        if a < b or stop - start == 0:
            return self._view[a:b].copy()
        return np.concatenate([self._view[a:], self._view[:b]])


def ring_bytes(capacity: int) -> int:
    """Bytes of `capacity` tick rows."""
    return 8 * NCOL * capacity


class SharedRing(Ring):
    """A ring in memory shared between processes: rows and `head` live in the shared buffer.

    One process writes (the loop's), any number read. `head` is an int64 slot beside the rows,
    stored after the row it publishes is complete; on x86-64 stores become visible to other
    cores in program order, so a reader that sees `head` also sees every row before it.
    """

    def __init__(self, capacity: int, head: memoryview, rows: memoryview) -> None:
        """Attach to shared memory: `head` is 8 bytes, `rows` ring_bytes(capacity); nothing is written."""
        self._head = head.cast("B").cast("q")
        super().__init__(capacity, rows)

    @property
    def head(self) -> int:
        return self._head[0]

    @head.setter
    def head(self, value: int) -> None:
        self._head[0] = value
