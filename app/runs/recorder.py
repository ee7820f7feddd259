"""The recorder thread: every tick of the active run from the ring into the database, the loop's
events turned into run states, and each run's results when it ends.

Every `writer_interval_s` (≤ 200 ms, so a crash loses at most that much) it takes the loop's
events, then stores the active run's new ticks as one chunk. When the loop reports a run's end it
stores the last ticks, the results document (`app.analysis.RunResults`: the whole record's
figures, the analysis by kind, what stopped it) and the loop's timing, and frees the run slot:
whatever fails there, the rig is free for the next run afterwards.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from controller import Program

from ..loop import AbortRun, EventKind, Loop, LoopEvent, Ring
from ..storage import chunks
from ..storage.models import Run, RunChunk, RunEvent, Sample, utcnow
from .analysis import analyze_run
from .data import read_rows
from .results import run_results, timing_figures
from .summary import SummaryWriter
from .state import RunStatus, check_transition

log = logging.getLogger(__name__)


@dataclass
class ActiveRun:
    """The run the loop is doing (or about to start), as the manager started it and the recorder stores it."""

    run_id: int
    kind: str
    protocol: dict[str, Any]
    expected: int
    sample: dict[str, Any]
    kc_n_per_m: float
    program: Program
    period_s: float
    ring_start: int | None = None
    written: int = 0
    summary: SummaryWriter = field(default_factory=SummaryWriter)
    """the run's summary blocks, built from each chunk as it is stored"""



class RunSlot:
    """The one active run: set by the manager when it starts one, cleared by the recorder at its end."""

    def __init__(self) -> None:
        self.active: ActiveRun | None = None
        self._idle = threading.Condition()

    def clear(self) -> None:
        with self._idle:
            self.active = None
            self._idle.notify_all()

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until no run is active."""
        deadline = time.monotonic() + timeout_s
        with self._idle:
            while self.active is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._idle.wait(left)
        return True


class LiveFeed(Protocol):
    """Where the recorder tells the live clients what happens (the console's live hub)."""

    def publish(self, msg: dict[str, Any]) -> None:
        """Queue an event for every live client (any thread)."""

    def run_started(self, run_id: int, ring_start: int) -> None:
        """A run's ticks start at ring position `ring_start`: frames from there on belong to it."""



class Recorder(threading.Thread):
    """Stores the active run's ticks and its end; keeps what the loop last said of the rig."""

    def __init__(self, sessions: sessionmaker[Session], loop: Loop, ring: Ring, feed: LiveFeed, slot: RunSlot,
                 period_s: float, writer_interval_s: float = 0.1) -> None:
        super().__init__(name="fibril-recorder", daemon=True)
        self.sessions = sessions
        self.loop = loop
        self.ring = ring
        self.feed = feed
        self.slot = slot
        self.period_s = period_s
        self.writer_interval_s = writer_interval_s
        self.console_priority: dict[str, Any] = {"requested": False, "granted": False, "detail": "not requested"}
        """How the console's threads are scheduled (stored with each run's timing)."""
        self.last_start_position_m: float | None = None
        self.last_fault: str | None = None
        """why the rig went to FAULT (from the loop's events), None once re-armed."""
        self._halt = threading.Event()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Store what is left, then end the thread."""
        self._halt.set()
        if self.is_alive():
            self.join(timeout_s)

    def run(self) -> None:
        while not self._halt.is_set():
            t0 = time.monotonic()
            try:
                self._drain_events()
                self._flush()
            except Exception:  # noqa: BLE001 — the recorder must outlive a bad cycle
                log.exception("recorder cycle failed")
            if self.slot.active is not None:
                gc.collect(0)
            self._halt.wait(max(0.0, self.writer_interval_s - (time.monotonic() - t0)))
        self._drain_events()
        self._flush()

    def _drain_events(self) -> None:
        events = self.loop.events
        while events:
            self._on_event(events.popleft())

    def _on_event(self, ev: LoopEvent) -> None:
        active = self.slot.active
        if ev.kind is EventKind.STARTED and active is not None and active.run_id == ev.run_id:
            active.ring_start = ev.ring_head
            self.last_start_position_m = ev.data.get("x_p0_m")
            self._set_status(ev.run_id, RunStatus.RUNNING, event=("started", 0, "", ev.data), started=True)
            self.feed.run_started(ev.run_id, ev.ring_head)
            self.feed.publish({"type": "run", "event": "started", "run_id": ev.run_id, "kind": active.kind,
                          "expected_ticks": active.expected, "ring_start": ev.ring_head})
        elif ev.kind is EventKind.ENDED and active is not None and active.run_id == ev.run_id:
            self._flush(until=ev.ring_head)
            self._finish(active, RunStatus(ev.status or "completed"), ev.reason, ev.data)
        elif ev.kind is EventKind.REJECTED and active is not None and active.run_id == ev.run_id:
            self._set_status(ev.run_id, RunStatus.FAILED, reason=ev.reason, event=("rejected", 0, ev.reason or "", {}))
            self.slot.clear()
            self.feed.publish({"type": "run", "event": "failed", "run_id": ev.run_id, "reason": ev.reason})
        elif ev.kind in (EventKind.ESTOP, EventKind.REARMED, EventKind.FAULT, EventKind.REARM_FAILED):
            if ev.kind in (EventKind.FAULT, EventKind.REARM_FAILED):
                self.last_fault = ev.reason
            elif ev.kind is EventKind.REARMED:
                self.last_fault = None
            self.feed.publish({"type": "rig", "event": ev.kind.value, "reason": ev.reason, **ev.data})

    def _flush(self, until: int | None = None) -> None:
        active = self.slot.active
        if active is None or active.ring_start is None:
            return
        head = self.ring.head if until is None else until
        start = active.ring_start + active.written
        if head <= start:
            return
        try:
            rows = self.ring.rows(start, head)
        except OverflowError as exc:
            self.loop.submit(AbortRun(active.run_id, f"ticks lost: {exc}"))
            raise
        if until is not None:
            rows = rows[: until - start]
        self._store_chunk(active, rows)

    def _store_chunk(self, active: ActiveRun, rows: NDArray[np.float64]) -> None:
        n = rows.shape[0]
        blob = chunks.pack(rows)
        active.summary.add(rows)
        blocks = active.summary.take()
        with self.sessions() as s:
            s.add(RunChunk(run_id=active.run_id, seq0=active.written, n=n, data=blob))
            for b in blocks:
                b.run_id = active.run_id
                s.add(b)
            s.execute(update(Run).where(Run.id == active.run_id).values(stored_ticks=active.written + n))
            s.commit()
        active.written += n

    def _finish(self, active: ActiveRun, status: RunStatus, reason: str | None, data: dict[str, Any] | None = None) -> None:
        """Store a run's end with its results; whatever happens, the rig is free for the next run afterwards."""
        try:
            rows = self._store_end(active, status, reason, dict(data or {}))
        except Exception as exc:  # noqa: BLE001 — a run must never stay active because its end could not be stored
            log.exception("run %s: storing its end failed", active.run_id)
            rows = None
            try:
                self._set_status(active.run_id, status, f"{reason or status.value} (its results could not be stored: "
                                 f"{type(exc).__name__}: {exc})")
            except Exception:  # noqa: BLE001 — the database itself is failing; a restart marks the run interrupted
                log.exception("run %s: its status could not be stored either", active.run_id)
        finally:
            self.slot.clear()
        self.feed.publish({"type": "run", "event": status.value, "run_id": active.run_id, "reason": reason,
                      "outcome": (data or {}).get("outcome"),
                      "stored_ticks": int(rows.shape[0]) if rows is not None else active.written})

    def _store_end(self, active: ActiveRun, status: RunStatus, reason: str | None,
                   data: dict[str, Any]) -> NDArray[np.float64]:
        outcome = data.pop("outcome", None)
        controller_report = data.pop("controller", None)
        active.summary.finish()
        with self.sessions() as s:
            for b in active.summary.take(everything=True):
                b.run_id = active.run_id
                s.add(b)
            s.commit()
        rows = read_rows(self.sessions, active.run_id)
        results = _guarded(f"run {active.run_id}: results", run_results, rows)
        rupture_seq = int(data.get("seq", rows.shape[0] - 1)) if outcome == "ruptured" else None
        results["analysis"] = _guarded(f"run {active.run_id}: analysis", analyze_run, active.kind, active.protocol,
                                       rows, active.sample, active.kc_n_per_m, rupture_seq)
        if outcome in ("limit", "estop", "fault"):
            results["stop"] = data
        if controller_report is not None:
            results["controller"] = controller_report
        timing = _guarded(f"run {active.run_id}: timing", timing_figures, rows, self.period_s)
        timing["priority"] = dict(self.loop.priority)
        timing["console_priority"] = dict(self.console_priority)
        with self.sessions() as s:
            run = s.get(Run, active.run_id)
            assert run is not None
            check_transition(RunStatus(run.status), status)
            run.status = status.value
            run.outcome = outcome
            run.results = results
            run.timing = timing
            run.stored_ticks = int(rows.shape[0])
            run.ended_at = utcnow()
            if status is not RunStatus.COMPLETED:
                run.failure_reason = reason
            if outcome:
                s.add(RunEvent(run_id=run.id, seq=data.get("seq"), kind=outcome, message=reason or "", data=data or None))
            if outcome == "ruptured":
                # The fibril broke: the sample takes no further run unless the operator says so.
                sample = s.get(Sample, run.sample_id)
                if sample is not None:
                    sample.ruptured_at = run.ended_at
                    sample.ruptured_run_id = run.id
            s.add(RunEvent(run_id=run.id, seq=int(rows.shape[0]), kind=status.value, message=reason or ""))
            s.commit()
        return rows

    def _set_status(
        self,
        run_id: int,
        status: RunStatus,
        reason: str | None = None,
        event: tuple[str, int, str, dict[str, Any]] | None = None,
        started: bool = False,
    ) -> None:
        with self.sessions() as s:
            run = s.get(Run, run_id)
            assert run is not None
            check_transition(RunStatus(run.status), status)
            run.status = status.value
            if reason:
                run.failure_reason = reason
            if started:
                run.started_at = utcnow()
            if status.finished:
                run.ended_at = utcnow()
            if event:
                kind, seq, msg, data = event
                s.add(RunEvent(run_id=run_id, seq=seq, kind=kind, message=msg, data=data or None))
            s.commit()




def _guarded(what: str, fn: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """fn(*args), or {"error": ...} if it raises: one failing figure must not cost a run its end."""
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001 — logged with its traceback, stored as the figure's error
        log.exception("%s failed", what)
        return {"error": f"{type(exc).__name__}: {exc}"}
