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

import logging
import math
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from ..errors import CorruptData
from ..loop import NCOL
from ..storage import chunks
from ..storage.models import RunChunk
from . import summary

log = logging.getLogger(__name__)

CHUNKS_PER_QUERY = 256
"""chunks fetched by one query while streaming (≈ 25 600 ticks, ≈ 2 MB of rows, at the defaults)."""


def iter_blocks(sessions: sessionmaker[Session], run_id: int, s0: int = 0, s1: int | None = None) -> Iterator[NDArray[np.float64]]:
    """The stored ticks `s0 ≤ seq < s1` of a run (all from `s0` when `s1` is None), in order, one chunk's rows at a time.

    Raises CorruptData (naming the run and the chunk, logged in one line) if the chunks leave a gap, a chunk cannot
    be unpacked, or it does not hold the ticks it says.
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
                raise _corrupt(f"run {run_id}: stored ticks jump from {expect} to {seq0}")
            try:
                rows = chunks.unpack(blob, NCOL)
            except (zlib.error, ValueError, TypeError) as exc:
                raise _corrupt(f"run {run_id}: chunk at tick {seq0} (ticks {seq0}–{seq0 + n - 1}) cannot be read: "
                               f"{exc}") from exc
            if rows.shape[0] != n:
                raise _corrupt(f"run {run_id}: chunk at tick {seq0} holds {rows.shape[0]} ticks, not {n}")
            expect = seq0 + n
            lo = max(0, s0 - seq0)
            hi = n if s1 is None else min(n, s1 - seq0)
            if hi > lo:
                yield rows[lo:hi]
        cursor = expect


def _corrupt(message: str) -> CorruptData:
    log.error("stored data damaged: %s", message)  # one line, for whoever looks after the database
    return CorruptData(f"{message}; the database holds damaged data for this run (restore it from a backup)")


def read_rows(sessions: sessionmaker[Session], run_id: int, s0: int = 0, s1: int | None = None) -> NDArray[np.float64]:
    """Every stored tick `s0 ≤ seq < s1` of a run in one array (all of them by default); raises if the chunks leave a gap.

    The array is allocated once and filled chunk by chunk (no list of parts joined at the end: half the peak).
    """
    if s1 is None:
        with sessions() as s:
            s1 = int(s.scalar(select(func.max(RunChunk.seq0 + RunChunk.n)).where(RunChunk.run_id == run_id)) or 0)
    out = np.empty((max(0, s1 - s0), NCOL))
    at = 0
    for block in iter_blocks(sessions, run_id, s0, s1):
        out[at:at + block.shape[0]] = block
        at += block.shape[0]
    return out[:at]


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


def bucket_ticks(s0: int, s1: int, max_points: int, unit: int = 1) -> int:
    """Ticks per bucket (a multiple of `unit`) so the ticks s0 … s1 − 1, cut at multiples of it, make at most
    ⌊max_points/2⌋ buckets; 1 when they are max_points or fewer (every tick as it is)."""
    ticks = s1 - s0
    if ticks <= max_points:
        return 1
    half = max_points // 2
    m = math.ceil(math.ceil(ticks / half) / unit) * unit
    while (s1 - 1) // m - s0 // m + 1 > half:
        m += unit
    return m


class MinMax:
    """Streaming min/max decimation of the ticks s0 … s1 − 1 to at most `max_points` rows (see the module).

    Buckets are cut at multiples of `bucket` ticks from seq 0 (so the first and last may be partial), the same
    cut the run's summary blocks make.
    """

    def __init__(self, s0: int, s1: int, max_points: int, unit: int = 1) -> None:
        if max_points < 2:
            raise ValueError("max_points must be at least 2")
        self.s0, self.s1 = s0, s1
        self.max_points = max_points
        self.bucket = bucket_ticks(s0, s1, max_points, unit)
        """ticks per bucket (1: every tick as it is)"""

    @property
    def decimated(self) -> bool:
        return self.bucket > 1

    def blocks(self, rows: Iterator[NDArray[np.float64]]) -> Iterator[NDArray[np.float64]]:
        """The decimated rows of the window's ticks `rows` (from s0 on, in order), in blocks."""
        return self.blocks_from(rows, self.s0)

    def blocks_from(self, rows: Iterator[NDArray[np.float64]], pos: int) -> Iterator[NDArray[np.float64]]:
        """The decimated rows of ticks `rows` from seq `pos` on, in order, in blocks."""
        if self.bucket == 1:
            yield from rows
            return
        m = self.bucket
        per = max(m, 65536)
        pending: list[NDArray[np.float64]] = []
        have = 0
        for b in rows:
            pending.append(b)
            have += b.shape[0]
            if have >= per:
                cut = ((pos + have) // m) * m - pos  # rows up to the last bucket boundary
                if cut > 0:
                    joined = np.concatenate(pending)
                    yield self.reduce(joined[:cut], pos)
                    pending, have, pos = [joined[cut:]], have - cut, pos + cut
        if have:
            yield self.reduce(np.concatenate(pending), pos)

    def reduce(self, block: NDArray[np.float64], seq0: int) -> NDArray[np.float64]:
        """Two rows per bucket of the ticks `block` from seq `seq0` (a bucket of one tick gives one)."""
        m = self.bucket
        n, ncol = block.shape
        out = []
        head = min(n, (-seq0) % m)
        if head:
            out.append(_bucket(block[:head]))
        full = (n - head) // m
        if full:
            out.append(_pairs(block[head:head + full * m].reshape(full, m, ncol)))
        rest = block[head + full * m:]
        if rest.shape[0]:
            out.append(_bucket(rest))
        return np.concatenate(out) if out else np.empty((0, ncol))


def _bucket(rows: NDArray[np.float64]) -> NDArray[np.float64]:
    return rows if rows.shape[0] == 1 else _pairs(rows.reshape(1, rows.shape[0], rows.shape[1]))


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


@dataclass(frozen=True)
class View:
    """A window's decimation and its rows: read from the ticks, or from the run's summary blocks."""

    decimation: MinMax
    source: str
    """"ticks" or "summary" (whole blocks of `block` ticks)"""
    rows: Iterator[NDArray[np.float64]]


RAW_TAIL_TICKS = 262_144
"""a summary level serves a running run's view if its blocks stored so far leave at most this many ticks to read."""


def view(sessions: sessionmaker[Session], run_id: int, stored_ticks: int, w: Window, max_points: int) -> View:
    """The window decimated to at most `max_points` rows, from the coarsest summary level that fits its buckets
    (the same rows the ticks give: the ticks past what the level's stored blocks cover are read as they are),
    else from the ticks."""
    raw_m = bucket_ticks(w.s0, w.s1, max_points)
    covered = summary.covered_ticks(sessions, run_id, stored_ticks) if raw_m > 1 else {}
    fits = [b for b, upto in covered.items() if b <= raw_m and w.s1 - upto <= RAW_TAIL_TICKS]
    if not fits:
        dec = MinMax(w.s0, w.s1, max_points)
        return View(dec, "ticks", dec.blocks(window_blocks(sessions, run_id, w)))
    block = max(fits)
    dec = MinMax(w.s0, w.s1, max_points, unit=block)
    return View(dec, f"summary of {block}-tick blocks", _from_summary(sessions, run_id, w, dec, block,
                                                                      stored_ticks, covered[block]))


def _from_summary(sessions: sessionmaker[Session], run_id: int, w: Window, dec: MinMax, block: int,
                  stored_ticks: int, covered: int) -> Iterator[NDArray[np.float64]]:
    m = dec.bucket
    first = -(-w.s0 // m)  # the first whole bucket
    end = min(w.s1, covered) // m  # past the last whole bucket the stored blocks cover
    if first >= end:  # no such bucket: the ticks
        yield from dec.blocks(window_blocks(sessions, run_id, w))
        return
    if w.s0 < first * m:
        yield dec.reduce(read_rows(sessions, run_id, w.s0, first * m), w.s0)
    group = m // block
    step = max(1, 4096 // group)  # buckets per read: ≤ 4096 blocks
    for j in range(first, end, step):
        k = min(step, end - j)
        stats = summary.read_blocks(sessions, run_id, block, j * group, (j + k) * group)
        yield summary.pairs(summary.merge_groups(stats, group))
    if w.s1 - end * m > 1 and w.s1 == stored_ticks == covered:  # the run's last, partial bucket: its blocks
        stats = summary.read_blocks(sessions, run_id, block, end * group, -(-w.s1 // block))
        yield summary.pairs(summary.merge(stats, np.ones(stats.shape[0]))[None])  # (its mean is not shown)
    elif end * m < w.s1:  # the rest from the ticks, in buckets cut as the summary's
        yield from dec.blocks_from(window_blocks(sessions, run_id, Window(w.t0_s, w.t1_s, end * m, w.s1)), end * m)
