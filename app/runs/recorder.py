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
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from controller import Program

from ..loop import AbortRun, EventKind, Loop, LoopEvent, Ring
from ..storage import chunks
from ..storage.models import RigEvent, Run, RunChunk, RunEvent, Sample, utcnow
from ..units import UM_PER_M, UN_PER_N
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
    calibration: dict[str, Any] | None = None
    """The calibration snapshot the run stores (`app.calibrations.snapshot`): its uncertainties reach the analysis."""
    holds: list[list[int | None]] | None = None
    """[first held seq, first seq after it (None while held)] of each hold."""
    approach_ticks: int = 0
    controller: str = ""
    """the controller's kind, as planned."""
    started_by: str = "api"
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
        self.database_waiting_since: float | None = None
        """When writes to the database began to fail (monotonic s), or None."""
        """why the rig went to FAULT (from the loop's events), None once re-armed."""
        self.rig_name = "twin"
        self.last_stop: dict[str, Any] | None = None
        """the e-stop or fault the rig is in (kind, reason, at), None once re-armed."""
        self.operation: dict[str, Any] | None = None
        """the latest rig operation (display units): op, status (running until the loop reports its end), reason,
        result, started_at, ended_at."""
        self._op_context: dict[str, Any] = {}
        self.last_tare: dict[str, Any] | None = None
        """the tare in use (SI): offset_n, at, and how it was measured; None: never tared since the console started."""
        self._ops = 0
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
                self._database_ok()
            except OperationalError as exc:  # a database locked (or gone) past its busy timeout: keep all, retry
                self._database_busy(exc)
            except Exception:  # noqa: BLE001 — the recorder must outlive a bad cycle
                log.exception("recorder cycle failed")
            if self.slot.active is not None:
                gc.collect(0)
            self._halt.wait(max(0.0, self.writer_interval_s - (time.monotonic() - t0)))
        self._drain_events()
        self._flush()

    def _drain_events(self) -> None:
        """Handle the loop's events in order; one that cannot be stored stays first, for the next cycle."""
        events = self.loop.events
        while events:
            self._on_event(events[0])
            events.popleft()

    def _database_busy(self, exc: OperationalError) -> None:
        if self.database_waiting_since is None:
            self.database_waiting_since = time.monotonic()
            log.warning("the database refuses writes (%s): the run's events and ticks wait in memory, retried every "
                        "%.2f s", exc.orig, self.writer_interval_s)

    def _database_ok(self) -> None:
        if self.database_waiting_since is not None:
            log.warning("the database takes writes again after %.1f s", time.monotonic() - self.database_waiting_since)
            self.database_waiting_since = None

    # -- the rig's operations ---------------------------------------------------------------
    def begin_operation(self, name: str, context: dict[str, Any]) -> dict[str, Any]:
        """A rig operation is about to be sent to the loop (called by the manager under its lock)."""
        self._ops += 1
        self._op_context = dict(context)
        self.operation = {"id": self._ops, "op": name, "status": "running", "reason": None, "result": None,
                          "started_at": utcnow().isoformat(), "ended_at": None}
        return dict(self.operation)

    def tare_snapshot(self) -> dict[str, Any]:
        """What a run keeps of the tare in use (SI)."""
        if self.last_tare is None:
            return {"offset_n": 0.0, "at": None, "note": "not tared since the console started"}
        return dict(self.last_tare)

    def _on_op_ended(self, ev: LoopEvent) -> None:
        data = dict(ev.data)
        name = str(data.get("op"))
        status = ev.status or "done"
        result = _display(data)
        if name == "tare" and status == "done":
            self.last_tare = {"offset_n": data["offset_n"], "at": utcnow().isoformat(), "n_ticks": data["n_ticks"],
                              "mean_n": data["mean_n"], "std_n": data["std_n"], "drift_n": data["drift_n"]}
            with self.sessions() as s:
                s.add(RigEvent(rig_name=self.rig_name, kind="tare", data=data,
                               message=f"tared: offset {data['offset_n'] * UN_PER_N:.4f} µN from the mean of "
                               f"{data['n_ticks']} ticks (σ {data['std_n'] * UN_PER_N:.4f} µN)"))
                s.commit()
        if name == "find_slack" and status == "done":
            result.update(self._store_slack(data))
        op = self.operation if self.operation is not None and self.operation["op"] == name else None
        if op is None or op["status"] != "running":
            op = {"id": None, "op": name, "started_at": None}  # refused by the loop before it began, or unannounced
        op.update({"status": status, "reason": ev.reason, "result": result, "ended_at": utcnow().isoformat()})
        self.operation = op
        self.feed.publish({"type": "rig", "event": "op_ended", "op": name, "status": status, "reason": ev.reason,
                           "result": result})

    def _store_slack(self, data: dict[str, Any]) -> dict[str, Any]:
        """The slack found: L0 = the measured length + (slack position − where that length was measured)."""
        ctx = self._op_context
        sample_id = int(data["sample_id"])
        slack = float(data["slack_m"])
        sd = float(data["uncertainty_m"])
        length = float(ctx["length_m"]) + slack - float(ctx["length_at_m"])
        with self.sessions() as s:
            sample = s.get(Sample, sample_id)
            if sample is not None:
                sample.slack_x_p_m = slack
                sample.slack_length_m = length
                sample.slack_length_sd_m = sd
                sample.slack_found_at = utcnow()
                s.commit()
        return {"sample_id": sample_id, "slack_x_p_um": slack * UM_PER_M, "slack_length_um": length * UM_PER_M,
                "uncertainty_um": sd * UM_PER_M, "length_at_um": float(ctx["length_at_m"]) * UM_PER_M,
                "length_at": ctx.get("length_at")}

    def _on_event(self, ev: LoopEvent) -> None:
        active = self.slot.active
        if ev.kind is EventKind.OP_ENDED:
            self._on_op_ended(ev)
        elif ev.kind in (EventKind.HELD, EventKind.RESUMED) and active is not None and active.run_id == ev.run_id:
            seq = int(ev.data.get("seq", 0))
            holds = active.holds if active.holds is not None else []
            active.holds = holds
            if ev.kind is EventKind.HELD:
                if not holds or holds[-1][0] != seq:  # once, even when storing the event is retried
                    holds.append([seq, None])
                msg = f"held at programme time {float(ev.data.get('program_t_s', 0.0)):.3f} s: the programme's clock stops"
            else:
                if holds and holds[-1][1] is None:
                    holds[-1][1] = seq
                msg = f"resumed after {int(ev.data.get('held_ticks', 0))} held ticks"
            with self.sessions() as s:
                s.add(RunEvent(run_id=ev.run_id, seq=seq, kind="hold" if ev.kind is EventKind.HELD else "resume",
                               message=msg, data=ev.data or None))
                s.commit()
            self.feed.publish({"type": "run", "event": "held" if ev.kind is EventKind.HELD else "resumed",
                               "run_id": ev.run_id, **ev.data})
        elif ev.kind is EventKind.STARTED and active is not None and active.run_id == ev.run_id:
            if active.ring_start is None:  # once, even when storing the start is retried
                active.ring_start = ev.ring_head
                self.last_start_position_m = ev.data.get("x_p0_m")
                active.approach_ticks = int(ev.data.get("approach_ticks", 0))  # counted in `expected` from the start
                # The live view learns of the run from the loop, before (and whether or not) the database does.
                self.feed.run_started(ev.run_id, ev.ring_head)
                self.feed.publish({"type": "run", "event": "started", "run_id": ev.run_id, "kind": active.kind,
                                   "expected_ticks": active.expected, "ring_start": ev.ring_head})
            self._set_status(ev.run_id, RunStatus.RUNNING, event=("started", 0, "", ev.data), started=True)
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
            if ev.kind is EventKind.REARMED:
                self.last_stop = None
            elif ev.kind is not EventKind.REARM_FAILED or self.last_stop is None:
                self.last_stop = {"kind": "estop" if ev.kind is EventKind.ESTOP else "fault", "reason": ev.reason,
                                  "at": utcnow().isoformat()}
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
        """Store a run's end with its results; whatever happens, the rig is free for the next run afterwards.

        A database that refuses writes for now (OperationalError: locked past its busy timeout) is the
        exception: the end is raised back, so the loop's event stays first in line and is stored on a later cycle.
        """
        try:
            rows = self._store_end(active, status, reason, dict(data or {}))
        except OperationalError:
            raise
        except Exception as exc:  # noqa: BLE001 — a run must never stay active because its end could not be stored
            log.exception("run %s: storing its end failed", active.run_id)
            rows = None
            try:
                self._set_status(active.run_id, status, f"{reason or status.value} (its results could not be stored: "
                                 f"{type(exc).__name__}: {exc})")
            except Exception:  # noqa: BLE001 — the database itself is failing; a restart marks the run interrupted
                log.exception("run %s: its status could not be stored either", active.run_id)
        self.slot.clear()
        self.feed.publish({"type": "run", "event": status.value, "run_id": active.run_id, "reason": reason,
                      "outcome": (data or {}).get("outcome"),
                      "stored_ticks": int(rows.shape[0]) if rows is not None else active.written})

    def _store_end(self, active: ActiveRun, status: RunStatus, reason: str | None,
                   data: dict[str, Any]) -> NDArray[np.float64]:
        outcome = data.pop("outcome", None)
        controller_report = data.pop("controller", None)
        clock = data.pop("clock", None)
        active.summary.finish()
        with self.sessions() as s:
            for b in active.summary.take(everything=True):
                b.run_id = active.run_id
                s.add(b)
            s.commit()
        rows = read_rows(self.sessions, active.run_id)
        programme = programme_rows(rows, active.approach_ticks, active.holds or [])
        results = _guarded(f"run {active.run_id}: results", run_results, programme)
        rupture_seq = int(data.get("seq", rows.shape[0] - 1)) if outcome == "ruptured" else None
        if rupture_seq is not None:  # its place among the programme's ticks
            rupture_seq = max(0, int(np.searchsorted(programme[:, 0], rupture_seq, side="right")) - 1)
        results["analysis"] = _guarded(f"run {active.run_id}: analysis", analyze_run, active.kind, active.protocol,
                                       programme, active.sample, active.kc_n_per_m, rupture_seq,
                                       active.calibration)
        point = results["analysis"].get("rupture") if isinstance(results["analysis"], dict) else None
        if isinstance(point, dict) and programme is not rows:  # back to the record's own tick numbers
            for key in ("seq", "break_seq"):
                if isinstance(point.get(key), int):
                    point[key] = int(programme[point[key], 0])
        if active.approach_ticks or active.holds:
            results["ticks"] = {"approach": active.approach_ticks,
                                "held": int(rows.shape[0] - programme.shape[0] - min(active.approach_ticks, rows.shape[0])),
                                "holds": [[a, rows.shape[0] if b is None else b] for a, b in active.holds or []],
                                "note": "results and analysis are of the programme's own ticks (approach and holds left out)"}
        if outcome in ("limit", "estop", "fault"):
            results["stop"] = data
        if controller_report is not None:
            results["controller"] = controller_report
        timing = _guarded(f"run {active.run_id}: timing", timing_figures, rows, self.period_s)
        if clock is not None:
            timing["device_clock"] = clock  # the DAQ's own account of the run: late reads, missed samples, late writes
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




def programme_rows(rows: NDArray[np.float64], approach_ticks: int, holds: list[list[int | None]]) -> NDArray[np.float64]:
    """The rows of the programme itself: without the approach's ticks and those of each hold (seq in [a, b))."""
    if not approach_ticks and not holds:
        return rows
    seq = rows[:, 0]
    keep = seq >= approach_ticks
    for a, b in holds:
        assert a is not None
        keep &= ~((seq >= a) & (seq < (np.inf if b is None else b)))
    return rows[keep]


def _display(data: dict[str, Any]) -> dict[str, Any]:
    """An operation's SI figures in display units: *_m → *_um, *_n → *_uN (others as they are)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key.endswith("_m") and isinstance(value, float):
            out[key[:-2] + "_um"] = value * UM_PER_M
        elif key.endswith("_n") and isinstance(value, float):
            out[key[:-2] + "_uN"] = value * UN_PER_N
        else:
            out[key] = value
    return out


def _guarded(what: str, fn: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """fn(*args), or {"error": ...} if it raises: one failing figure must not cost a run its end."""
    try:
        return fn(*args)
    except Exception as exc:  # noqa: BLE001 — logged with its traceback, stored as the figure's error
        log.exception("%s failed", what)
        return {"error": f"{type(exc).__name__}: {exc}"}
