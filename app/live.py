"""Live stream to websocket clients: batched tick frames and status events.

Frames are JSON (orjson), text messages, one of:

- `{"type": "state", "rig": {...}, "run": {...} | null}` — on connect, then about 5 times a second;
- `{"type": "ticks", "run_id", "seq0", "n", "t_s": [...], "f_cmd_uN": [...], "f_uN": [...],
  "x_p_cmd_um": [...], "x_p_um": [...], "strain": [...], "x_ff_um": [...], "x_fb_um": [...],
  "f_cmp_uN": [...], "late_us": [...]}` — every tick since the previous frame, `seq` continuous
  within a run (`seq0` is the first tick's sequence number in its run);
- `{"type": "gap", "run_id", "from_seq", "to_seq"}` — this client fell behind and missed
  ticks from_seq..to_seq−1 (its queue was full; other clients and the loop are unaffected);
- `{"type": "run" | "rig", "event": ..., ...}` — run started/completed/aborted/failed, e-stop.

Each client has a bounded queue; the broadcaster never waits for a client.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import orjson
from numpy.typing import NDArray

from .loop import COL, DISPLAY_COLUMNS, Ring, column_table

# Live frames carry every display column but seq (given once per frame as seq0).
_FRAME_COLUMNS = tuple(c for c in DISPLAY_COLUMNS if c[0] != "seq")
MAX_TICKS_PER_FRAME = 5000


def tick_frame(run_id: int, rows: NDArray[np.float64]) -> dict[str, Any]:
    """A ticks frame in display units for consecutive rows of one run."""
    frame: dict[str, Any] = {"type": "ticks", "run_id": run_id, "seq0": int(rows[0, COL["seq"]]), "n": int(rows.shape[0])}
    for name, col, scale in _FRAME_COLUMNS:
        frame[name] = rows[:, COL[col]] * scale
    return frame


def encode(msg: dict[str, Any]) -> str:
    return orjson.dumps(msg, option=orjson.OPT_SERIALIZE_NUMPY).decode()


@dataclass(eq=False)
class Client:
    """One websocket client's bounded outbox (hashed by identity: the hub keeps a set of them)."""

    queue: asyncio.Queue[str]
    missed: list[int] | None = None  # [run_id, from_seq, to_seq]
    skipped_frames: int = 0
    sent_frames: int = 0


@dataclass
class RunMark:
    run_id: int
    ring_start: int


@dataclass
class Hub:
    """Fans the ring and the console's events out to websocket clients."""

    ring: Ring
    state: Callable[[], dict[str, Any]]
    frame_hz: float = 25.0
    client_queue: int = 64
    clients: set[Client] = field(default_factory=set)
    _events: deque[dict[str, Any]] = field(default_factory=deque)
    _marks: deque[RunMark] = field(default_factory=deque)
    _sent: int = 0
    _task: asyncio.Task[None] | None = None

    # -- producers (any thread) ------------------------------------------------------------
    def publish(self, msg: dict[str, Any]) -> None:
        """Queue an event for every client (thread-safe)."""
        self._events.append(msg)

    def run_started(self, run_id: int, ring_start: int) -> None:
        """Ticks from `ring_start` on belong to run `run_id` (the manager says so before it publishes the start)."""
        self._marks.append(RunMark(run_id, ring_start))

    # -- consumers -------------------------------------------------------------------------
    def add_client(self) -> Client:
        c = Client(asyncio.Queue(self.client_queue))
        self.clients.add(c)
        c.queue.put_nowait(encode({"type": "state", **self.state(), "columns": column_table()}))
        return c

    def remove_client(self, c: Client) -> None:
        self.clients.discard(c)

    async def start(self) -> None:
        self._sent = self.ring.head
        self._task = asyncio.create_task(self._run(), name="live-broadcaster")

    async def stop(self) -> None:
        if self._task:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    async def _run(self) -> None:
        period = 1.0 / self.frame_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        k = 0
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            k += 1
            self.broadcast_once(send_state=(k % max(1, int(self.frame_hz / 5)) == 0))

    def broadcast_once(self, send_state: bool = False) -> None:
        """Send what is new: ticks since the last frame (split at run boundaries), events, state.

        Events are taken before the ring's head, so every tick an event speaks of (a run's last
        tick before its "completed") is sent first; "started" events go out before the ticks.
        """
        events = [self._events.popleft() for _ in range(len(self._events))]
        for msg in events:
            if msg.get("type") == "run" and msg.get("event") == "started":
                self._fanout(encode(msg))
        head = self.ring.head
        start = self._sent
        # Ticks the ring has already overwritten are lost to live clients only (the recorder keeps them).
        start = max(start, head - self.ring.capacity)
        while start < head:
            mark = self._current_mark(start)
            if mark is None:
                break  # only runs write the ring: these ticks are a run the recorder has not announced yet
            end = min(head, start + MAX_TICKS_PER_FRAME)
            nxt = self._next_mark_start(start)
            if nxt is not None:
                end = min(end, nxt)
            rows = self.ring.rows(start, end)
            # A run's rows count seq from 0 at its mark; rows that do not are the next run, not announced yet.
            first = start - mark.ring_start
            mine = int(np.count_nonzero(np.cumprod(rows[:, COL["seq"]] == np.arange(first, first + rows.shape[0]))))
            self._fanout_ticks(mark.run_id, rows[:mine])
            start += mine
            if mine < rows.shape[0]:
                break
        self._sent = start
        for msg in events:
            if not (msg.get("type") == "run" and msg.get("event") == "started"):
                self._fanout(encode(msg))
        if send_state:
            self._fanout(encode({"type": "state", **self.state()}))

    def _current_mark(self, idx: int) -> RunMark | None:
        marks = self._marks
        while len(marks) > 1 and marks[1].ring_start <= idx:
            marks.popleft()
        if marks and marks[0].ring_start <= idx:
            return marks[0]
        return None

    def _next_mark_start(self, idx: int) -> int | None:
        for m in self._marks:
            if m.ring_start > idx:
                return m.ring_start
        return None

    def _fanout(self, text: str) -> None:
        for c in list(self.clients):
            if c.queue.full():
                c.skipped_frames += 1
                continue
            c.queue.put_nowait(text)
            c.sent_frames += 1

    def _fanout_ticks(self, run_id: int, rows: NDArray[np.float64]) -> None:
        if rows.shape[0] == 0:
            return
        seq0 = int(rows[0, COL["seq"]])
        seq_end = seq0 + rows.shape[0]
        text = encode(tick_frame(run_id, rows))
        for c in list(self.clients):
            q = c.queue
            if c.missed is not None:
                if q.maxsize - q.qsize() >= 2:
                    rid, a, b = c.missed
                    q.put_nowait(encode({"type": "gap", "run_id": rid, "from_seq": a, "to_seq": b}))
                    c.missed = None
            if c.missed is None and not q.full():
                q.put_nowait(text)
                c.sent_frames += 1
                continue
            c.skipped_frames += 1
            if c.missed is None or c.missed[0] != run_id:
                c.missed = [run_id, seq0, seq_end]
            else:
                c.missed[2] = seq_end
