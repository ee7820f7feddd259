"""Multi-resolution summaries of a run's ticks, written as it records, so a view of a long run reads kilobytes.

At each level a run's ticks are cut into blocks of `block` ticks (1024 · 4^k, from seq 0), and each
block keeps, for every column, its minimum, maximum and mean and the seq of its minimum and of its
maximum (`STATS`). A level's block is its four blocks one level down, merged; the run's last block
at each level is partial. The recorder feeds every chunk it stores to a `SummaryWriter` and stores
the blocks it completes (`run_summaries`), and the rest when the run ends.

A decimated view whose buckets are whole blocks of a level (`app/runs/data.py`) reads those blocks
instead of the ticks, and gives exactly what decimating the ticks gives: each bucket's minimum and
maximum of every column, in the order they came.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from ..loop import NCOL
from ..storage import chunks
from ..storage.models import RunSummary

LEVELS: tuple[int, ...] = tuple(1024 * 4 ** k for k in range(6))
"""ticks per block at each level: 1024 … 1 048 576 (1 s … 17.5 min at 1 kHz)."""
FAN = 4
MIN, MAX, MEAN, SEQ_MIN, SEQ_MAX = range(5)
STATS = 5
FLUSH_BLOCKS = 64
"""completed blocks of a level held before they are stored (level 0: about a minute at 1 kHz)."""


def block_stats(rows: NDArray[np.float64], block: int) -> NDArray[np.float64]:
    """(k, STATS, columns) figures of the k = len(rows) / block whole blocks of `rows` (rows[:, 0] is seq)."""
    k = rows.shape[0] // block
    b = rows[: k * block].reshape(k, block, rows.shape[1])
    out = np.empty((k, STATS, rows.shape[1]))
    i_min = np.argmin(b, axis=1)
    i_max = np.argmax(b, axis=1)
    seq = b[:, :, 0]
    out[:, MIN] = np.take_along_axis(b, i_min[:, None, :], axis=1)[:, 0, :]
    out[:, MAX] = np.take_along_axis(b, i_max[:, None, :], axis=1)[:, 0, :]
    out[:, MEAN] = b.mean(axis=1)
    out[:, SEQ_MIN] = np.take_along_axis(seq, i_min, axis=1)
    out[:, SEQ_MAX] = np.take_along_axis(seq, i_max, axis=1)
    return out


def merge(stats: NDArray[np.float64], counts: NDArray[np.float64]) -> NDArray[np.float64]:
    """One block's figures from its consecutive child blocks' (c, STATS, columns), each of counts[i] ticks."""
    out = np.empty(stats.shape[1:])
    j_min = np.argmin(stats[:, MIN], axis=0)  # the first child holding the minimum: its first tick of it
    j_max = np.argmax(stats[:, MAX], axis=0)
    cols = np.arange(stats.shape[2])
    out[MIN] = stats[j_min, MIN, cols]
    out[MAX] = stats[j_max, MAX, cols]
    out[SEQ_MIN] = stats[j_min, SEQ_MIN, cols]
    out[SEQ_MAX] = stats[j_max, SEQ_MAX, cols]
    out[MEAN] = (stats[:, MEAN] * counts[:, None]).sum(axis=0) / counts.sum()
    return out


def merge_groups(stats: NDArray[np.float64], group: int) -> NDArray[np.float64]:
    """(k, …) figures of k·group equal consecutive blocks (k, STATS, columns), merged `group` at a time."""
    k = stats.shape[0] // group
    g = stats[: k * group].reshape(k, group, STATS, stats.shape[2])
    out = np.empty((k, STATS, stats.shape[2]))
    j_min = np.argmin(g[:, :, MIN], axis=1)
    j_max = np.argmax(g[:, :, MAX], axis=1)

    def pick(stat: int, j: NDArray[np.intp]) -> NDArray[np.float64]:
        return np.take_along_axis(g[:, :, stat], j[:, None, :], axis=1)[:, 0, :]

    out[:, MIN], out[:, SEQ_MIN] = pick(MIN, j_min), pick(SEQ_MIN, j_min)
    out[:, MAX], out[:, SEQ_MAX] = pick(MAX, j_max), pick(SEQ_MAX, j_max)
    out[:, MEAN] = g[:, :, MEAN].mean(axis=1)
    return out


class SummaryWriter:
    """Builds a run's summary blocks from its ticks as they are stored; `take` hands over what is ready."""

    def __init__(self, ncol: int = NCOL) -> None:
        self.ncol = ncol
        self._raw = np.empty((0, ncol))
        self._children: list[list[tuple[NDArray[np.float64], float]]] = [[] for _ in LEVELS]
        """per level above 0: its blocks' completed children (figures, ticks) not yet merged"""
        self._ready: list[list[NDArray[np.float64]]] = [[] for _ in LEVELS]
        self._next: list[int] = [0 for _ in LEVELS]
        """per level: index of the first block not yet handed over"""

    def add(self, rows: NDArray[np.float64]) -> None:
        raw = np.concatenate([self._raw, rows]) if self._raw.size else rows
        whole = (raw.shape[0] // LEVELS[0]) * LEVELS[0]
        if whole:
            for s in block_stats(raw[:whole], LEVELS[0]):
                self._complete(0, s, float(LEVELS[0]))
        self._raw = raw[whole:].copy()

    def _complete(self, level: int, stats: NDArray[np.float64], ticks: float) -> None:
        self._ready[level].append(stats)
        if level + 1 < len(LEVELS):
            kids = self._children[level + 1]
            kids.append((stats, ticks))
            if len(kids) == FAN:
                self._children[level + 1] = []
                self._complete(level + 1, merge(np.stack([k[0] for k in kids]), np.array([k[1] for k in kids])),
                               sum(k[1] for k in kids))

    def finish(self) -> None:
        """The run has ended: its partial last block at every level."""
        partial: tuple[NDArray[np.float64], float] | None = None
        if self._raw.shape[0]:
            partial = (block_stats(self._raw, self._raw.shape[0])[0], float(self._raw.shape[0]))
            self._raw = np.empty((0, self.ncol))
            self._ready[0].append(partial[0])
        for level in range(1, len(LEVELS)):
            kids = self._children[level] + ([partial] if partial is not None else [])
            self._children[level] = []
            if not kids:
                partial = None
                continue
            partial = (merge(np.stack([k[0] for k in kids]), np.array([k[1] for k in kids])), sum(k[1] for k in kids))
            self._ready[level].append(partial[0])

    def take(self, everything: bool = False) -> list[RunSummary]:
        """Rows of the blocks ready (only levels holding FLUSH_BLOCKS of them, unless `everything`), for any run id."""
        out = []
        for level, block in enumerate(LEVELS):
            ready = self._ready[level]
            if ready and (everything or len(ready) >= FLUSH_BLOCKS):
                arr = np.stack(ready)
                out.append(RunSummary(block=block, block0=self._next[level], n=arr.shape[0],
                                      data=chunks.pack(arr.reshape(arr.shape[0], -1))))
                self._next[level] += arr.shape[0]
                self._ready[level] = []
        return out


def covered_ticks(sessions: sessionmaker[Session], run_id: int, stored_ticks: int) -> dict[int, int]:
    """Per level, how many of the run's first ticks its stored blocks cover (all `stored_ticks` once the run has
    ended; while it records, its whole blocks stored so far)."""
    with sessions() as s:
        got = {int(b): int(n or 0) for b, n in s.execute(select(RunSummary.block, func.sum(RunSummary.n))
                                                         .where(RunSummary.run_id == run_id).group_by(RunSummary.block))}
    return {b: min(stored_ticks, got[b] * b) for b in LEVELS if got.get(b)}


def complete_levels(sessions: sessionmaker[Session], run_id: int, stored_ticks: int) -> set[int]:
    """The levels whose stored blocks cover all `stored_ticks` ticks of the run."""
    with sessions() as s:
        got = {int(b): int(n or 0) for b, n in s.execute(select(RunSummary.block, func.sum(RunSummary.n))
                                                         .where(RunSummary.run_id == run_id).group_by(RunSummary.block))}
    return {b for b in LEVELS if stored_ticks and got.get(b, 0) == math.ceil(stored_ticks / b)}


def read_blocks(sessions: sessionmaker[Session], run_id: int, block: int, j0: int, j1: int) -> NDArray[np.float64]:
    """Figures (j1 − j0, STATS, columns) of the run's blocks j0 … j1 − 1 at level `block`."""
    with sessions() as s:
        first = s.scalar(select(func.max(RunSummary.block0)).where(
            RunSummary.run_id == run_id, RunSummary.block == block, RunSummary.block0 <= j0))
        rows = s.execute(select(RunSummary.block0, RunSummary.n, RunSummary.data).where(
            RunSummary.run_id == run_id, RunSummary.block == block, RunSummary.block0 >= (first or 0),
            RunSummary.block0 < j1).order_by(RunSummary.block0)).all()
    parts = []
    for block0, n, blob in rows:
        arr = chunks.unpack(blob, STATS * NCOL).reshape(n, STATS, NCOL)
        lo, hi = max(0, j0 - block0), min(n, j1 - block0)
        if hi > lo:
            parts.append(arr[lo:hi])
    out = np.concatenate(parts) if parts else np.empty((0, STATS, NCOL))
    if out.shape[0] != j1 - j0:
        raise RuntimeError(f"run {run_id}: summary level {block} holds {out.shape[0]} of blocks {j0} … {j1 - 1}")
    return out


def pairs(stats: NDArray[np.float64]) -> NDArray[np.float64]:
    """(k, STATS, columns) bucket figures → (2k, columns): per bucket and column the earlier extreme, then the later."""
    min_first = stats[:, SEQ_MIN] <= stats[:, SEQ_MAX]
    out = np.empty((2 * stats.shape[0], stats.shape[2]))
    out[0::2] = np.where(min_first, stats[:, MIN], stats[:, MAX])
    out[1::2] = np.where(min_first, stats[:, MAX], stats[:, MIN])
    return out
