"""A run's stored ticks read by window, in bounded blocks, and decimated so no extreme is lost.

The chunks of a run are keyed by `(run_id, seq0)` (the unique index of `run_chunks`), so a window
of ticks `[s0, s1)` reads only the chunks that hold them: the one that holds `s0` is found by an
index seek (the greatest `seq0 ≤ s0`), and the rest follow in `seq0` order, a bounded page of
chunks per query. Nothing here builds a whole run in memory unless asked (`read_rows`).

Decimation (`MinMax`): a window of n ticks shown as at most N points per column is cut into
buckets of m = ⌈n / ⌊N/2⌋⌉ consecutive ticks, and each bucket gives two rows: for every column,
the value of its extreme (minimum or maximum) that comes first in the bucket, then the other. So
every bucket keeps each column's minimum and maximum (a one-tick spike survives any zoom level),
seq and t_s run from each bucket's first tick to its last, and a window of at most N ticks comes
back whole, tick by tick.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from ..loop import NCOL
from ..storage import chunks
from ..storage.models import RunChunk

CHUNKS_PER_QUERY = 256
"""chunks fetched by one query while streaming (≈ 25 600 ticks, ≈ 2 MB of rows, at the defaults)."""


def iter_blocks(sessions: sessionmaker[Session], run_id: int, s0: int = 0, s1: int | None = None) -> Iterator[NDArray[np.float64]]:
    """The stored ticks `s0 ≤ seq < s1` of a run (all from `s0` when `s1` is None), in order, one chunk's rows at a time.

    Raises RuntimeError if the chunks leave a gap or a chunk does not hold the ticks it says.
    """
    if s1 is not None and s1 <= s0:
        return
    with sessions() as s:
        first = s.scalar(select(func.max(RunChunk.seq0)).where(RunChunk.run_id == run_id, RunChunk.seq0 <= s0))
    if first is None:
        first = 0
        if s0 > 0:
            return
    cursor = int(first)
    expect = cursor
    while s1 is None or cursor < s1:
        q = select(RunChunk.seq0, RunChunk.n, RunChunk.data).where(RunChunk.run_id == run_id, RunChunk.seq0 >= cursor)
        if s1 is not None:
            q = q.where(RunChunk.seq0 < s1)
        with sessions() as s:
            page = s.execute(q.order_by(RunChunk.seq0).limit(CHUNKS_PER_QUERY)).all()
        if not page:
            return
        for seq0, n, blob in page:
            if seq0 != expect:
                raise RuntimeError(f"run {run_id}: stored ticks jump from {expect} to {seq0}")
            rows = chunks.unpack(blob, NCOL)
            if rows.shape[0] != n:
                raise RuntimeError(f"run {run_id}: chunk at {seq0} holds {rows.shape[0]} ticks, not {n}")
            expect = seq0 + n
            lo = max(0, s0 - seq0)
            hi = n if s1 is None else min(n, s1 - seq0)
            if hi > lo:
                yield rows[lo:hi]
        cursor = expect


def read_rows(sessions: sessionmaker[Session], run_id: int, s0: int = 0, s1: int | None = None) -> NDArray[np.float64]:
    """Every stored tick `s0 ≤ seq < s1` of a run in one array (all of them by default); raises if the chunks leave a gap."""
    parts = list(iter_blocks(sessions, run_id, s0, s1))
    return np.concatenate(parts) if parts else np.empty((0, NCOL))


def rebatch(blocks: Iterator[NDArray[np.float64]], rows: int) -> Iterator[NDArray[np.float64]]:
    """The same ticks in blocks of `rows` rows each (the last one shorter)."""
    pending: list[NDArray[np.float64]] = []
    have = 0
    for b in blocks:
        pending.append(b)
        have += b.shape[0]
        if have >= rows:
            joined = np.concatenate(pending)
            cut = (have // rows) * rows
            for i in range(0, cut, rows):
                yield joined[i:i + rows]
            pending = [joined[cut:]] if cut < have else []
            have -= cut
    if have:
        yield np.concatenate(pending)


@dataclass(frozen=True)
class Window:
    """The ticks `s0 ≤ seq < s1` of a run, those whose t_s lies in `t0_s … t1_s`."""

    t0_s: float
    t1_s: float
    s0: int
    s1: int

    @property
    def ticks(self) -> int:
        return self.s1 - self.s0


TOLERANCE_TICKS = 1e-6
"""how far (in periods) a bound may miss a tick's time and still take it: t = 123.46 s takes tick 123 460 of a
1 ms loop, whose stored t_s is 123.46000000000001."""


def window(period_s: float, stored_ticks: int, t0_s: float | None, t1_s: float | None) -> Window:
    """The window of ticks from t0_s to t1_s (both included; None: the run's first or last tick).

    Tick `seq` was stored at `t_s = seq · period_s`, so the bounds are found without reading a tick;
    a bound within a millionth of a period of a tick's time takes that tick.
    """
    last = max(0, stored_ticks - 1)
    t0 = 0.0 if t0_s is None else float(t0_s)
    t1 = last * period_s if t1_s is None else float(t1_s)
    if t1 < t0 or stored_ticks == 0:
        return Window(t0, t1, 0, 0)
    s0 = max(0, math.ceil(t0 / period_s - TOLERANCE_TICKS))
    s1 = max(0, math.floor(t1 / period_s + TOLERANCE_TICKS) + 1)
    return Window(t0, t1, min(s0, stored_ticks), min(max(s1, s0), stored_ticks))


class MinMax:
    """Streaming min/max decimation of `ticks` consecutive rows to at most `max_points` rows (see the module)."""

    def __init__(self, ticks: int, max_points: int) -> None:
        if max_points < 2:
            raise ValueError("max_points must be at least 2")
        self.ticks = ticks
        self.max_points = max_points
        self.bucket = 1 if ticks <= max_points else math.ceil(ticks / (max_points // 2))
        """ticks per bucket (1: every tick as it is)"""

    @property
    def decimated(self) -> bool:
        return self.bucket > 1

    def blocks(self, rows: Iterator[NDArray[np.float64]]) -> Iterator[NDArray[np.float64]]:
        """The decimated rows of the window's ticks `rows`, in order, in blocks."""
        if self.bucket == 1:
            yield from rows
            return
        m = self.bucket
        per = max(1, 65536 // m) * m  # whole buckets per step, ≈ 64 k ticks at most unless a bucket is larger
        for block in rebatch(rows, per):
            yield self.reduce(block)

    def reduce(self, block: NDArray[np.float64]) -> NDArray[np.float64]:
        """Two rows per bucket of `self.bucket` rows of `block` (a last partial bucket of one row gives one)."""
        m = self.bucket
        n, ncol = block.shape
        full = n // m
        out = []
        if full:
            out.append(_pairs(block[: full * m].reshape(full, m, ncol)))
        rest = block[full * m:]
        if rest.shape[0] == 1:
            out.append(rest)
        elif rest.shape[0] > 1:
            out.append(_pairs(rest.reshape(1, rest.shape[0], ncol)))
        return np.concatenate(out) if out else np.empty((0, ncol))


def _pairs(buckets: NDArray[np.float64]) -> NDArray[np.float64]:
    """(b, m, c) buckets → (2b, c): per bucket and column, the earlier of its two extremes, then the later."""
    # NaN never appears in stored ticks; nanargmin would hide one if it did, argmin shows it.
    i_min = np.argmin(buckets, axis=1)
    i_max = np.argmax(buckets, axis=1)
    first = np.minimum(i_min, i_max)[:, None, :]
    second = np.maximum(i_min, i_max)[:, None, :]
    a = np.take_along_axis(buckets, first, axis=1)[:, 0, :]
    b = np.take_along_axis(buckets, second, axis=1)[:, 0, :]
    out = np.empty((2 * buckets.shape[0], buckets.shape[2]))
    out[0::2] = a
    out[1::2] = b
    return out


def window_blocks(sessions: sessionmaker[Session], run_id: int, w: Window) -> Iterator[NDArray[np.float64]]:
    """The stored ticks of window `w`, in chunk-sized blocks."""
    return iter_blocks(sessions, run_id, w.s0, w.s1)
