"""The preallocated ring buffer the loop writes its tick rows into (columns: `app.loop.columns`).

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

from .columns import NCOL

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
