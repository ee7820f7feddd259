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

pack_row = struct.Struct(f"{NCOL}d").pack_into
"""pack_row(ring.data, byte_offset, *row): write one row in a single call (native float64, as `array('d')`)."""


class Ring:
    """Single-writer ring of tick rows; `head` counts every row ever written."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be positive")
        self.capacity = capacity
        self.data = array("d", bytes(8 * NCOL * capacity))
        self._view = np.frombuffer(self.data, dtype=np.float64).reshape(capacity, NCOL)
        self.head = 0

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
