"""Run orchestration: start, abort and e-stop; the recorder thread that stores every tick.

The API threads call `start`/`abort`/`estop`; they build the test (controller filters are
discretised here, never on the loop thread) and hand it to the loop through its command queue.
The recorder thread moves ticks from the ring to the database in chunks every
`writer_interval_s` (≤ 200 ms, so a crash loses at most that much), turns the loop's events
into run states, and computes each run's results when it ends.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from controller import ControllerSettings, Program
from controller.safety import LimitMonitor, RuptureDetector, SafetyLimits
from hardware import FibrilMount

from ..errors import Conflict, NotFound
from ..loop import (
    COLUMNS,
    NCOL,
    AbortRun,
    EStop,
    EventKind,
    Loop,
    LoopEvent,
    LoopPlan,
    Rearm,
    RigInfo,
    RigState,
    Ring,
    StartRun,
    StrainReference,
)
from ..protocols import AnyProtocol
from ..storage import chunks
from ..storage.models import Run, RunChunk, RunEvent, utcnow
from ..units import N_PER_UN, PCT_PER_FRACTION
from .analysis import analyze_run
from .planner import RunPlanner, SafetyDefaults, controller_for_rig, sample_snapshot

__all__ = ["RunManager", "SafetyDefaults", "controller_for_rig", "read_rows", "sample_snapshot"]
from .results import run_results, timing_figures
from .state import RunStatus, check_transition

log = logging.getLogger(__name__)


@dataclass
class _Active:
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



class LiveFeed(Protocol):
    """Where the manager tells the live clients what happens (the console's live hub)."""

    def publish(self, msg: dict[str, Any]) -> None:
        """Queue an event for every live client (any thread)."""

    def run_started(self, run_id: int, ring_start: int) -> None:
        """A run's ticks start at ring position `ring_start`: frames from there on belong to it."""

class RunManager:
    """Starts runs on the loop and records them."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        rig: RigInfo,
        loop: Loop,
        ring: Ring,
        feed: LiveFeed,
        writer_interval_s: float = 0.1,
        safety: SafetyDefaults | None = None,
        rig_name: str = "twin",
    ) -> None:
        self.rig_name = rig_name
        self.process_priority: dict[str, Any] = {"requested": False, "granted": False, "detail": "not requested"}
        """How the console's other threads are scheduled (set by the console)."""
        self.safety = safety or SafetyDefaults()
        self.planner = RunPlanner(rig, self.safety, rig_name)
        """Validates every run request (manual or queued) into a plan."""
        self.sessions = sessions
        self.rig = rig
        self.loop = loop
        self.ring = ring
        self.feed = feed
        self.publish = feed.publish
        self.writer_interval_s = writer_interval_s
        self._lock = threading.Lock()
        self._active: _Active | None = None
        self.held_by: int | None = None
        """Id of the queue that holds the rig; starts from elsewhere get 409 while it is set."""
        self.last_start_position_m: float | None = None
        self.last_fault: str | None = None
        """why the rig went to FAULT (from the loop's events), None once re-armed."""
        self._stop = threading.Event()
        self._idle = threading.Condition()
        self._thread = threading.Thread(target=self._record, name="fibril-recorder", daemon=True)

    # -- lifecycle -------------------------------------------------------------------------
    def recover(self) -> list[int]:
        """Mark runs left pending or running by an earlier process as interrupted; returns their ids."""
        with self.sessions() as s:
            stale = s.scalars(select(Run).where(Run.status.in_([RunStatus.PENDING.value, RunStatus.RUNNING.value]))).all()
            for run in stale:
                stored = s.scalars(select(RunChunk.n).where(RunChunk.run_id == run.id)).all()
                run.stored_ticks = int(sum(stored))
                run.status = RunStatus.INTERRUPTED.value
                run.failure_reason = "the console stopped during the run; the ticks stored until then are kept"
                run.ended_at = run.ended_at or utcnow()
                s.add(RunEvent(run_id=run.id, seq=run.stored_ticks, kind="interrupted", message=run.failure_reason))
            s.commit()
            return [r.id for r in stale]

    def start_recorder(self) -> None:
        self._thread.start()

    def shutdown(self, timeout_s: float = 5.0) -> None:
        """End an active run cleanly (aborted, every tick flushed), then stop recording."""
        active = self._active
        if active is not None:
            self.loop.submit(AbortRun(active.run_id, "the console was shut down"))
            self.wait_idle(timeout_s)
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until no run is active."""
        deadline = time.monotonic() + timeout_s
        with self._idle:
            while self._active is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._idle.wait(left)
        return True

    @property
    def active_run_id(self) -> int | None:
        a = self._active
        return a.run_id if a else None

    def progress(self) -> dict[str, Any] | None:
        """The running test's progress (display units), None when no test runs on the loop."""
        a = self._active
        run_id = self.loop.active_run_id
        if a is None or run_id != a.run_id:
            return None
        k = self.loop.active_k
        t = k * a.period_s
        return {"id": run_id, "elapsed_s": t, "total_s": a.expected * a.period_s, "elapsed_ticks": k,
                "expected_ticks": a.expected, "phase": a.program.phase(t)}

    @property
    def active_length_m(self) -> float | None:
        """Initial length L0 of the running test's sample [m]."""
        a = self._active
        return a.sample.get("length_m") if a is not None else None

    # -- requests from the API -------------------------------------------------------------
    def start(
        self,
        sample_id: int,
        protocol: AnyProtocol | None,
        protocol_id: int | None,
        controller: ControllerSettings,
        queue_id: int | None = None,
    ) -> int:
        """Create a run and start it on the rig; returns its id."""
        with self._lock:
            if self.held_by is not None and queue_id != self.held_by:
                raise Conflict(f"the rig is held by queue {self.held_by}; pause or cancel it to start a run by hand")
            if self._active is not None:
                raise Conflict(f"the rig is busy with run {self._active.run_id}; abort it or wait until it ends")
            if self.loop.state is not RigState.IDLE:
                raise Conflict(f"the rig is {self.loop.state.value}; re-arm it before starting a run")
            with self.sessions() as s:
                planned = self.planner.plan(s, sample_id, protocol, protocol_id, controller)
                sample, protocol, program = planned.sample, planned.protocol, planned.program
                controller, ctrl, kc = planned.controller, planned.built, planned.kc_n_per_m
                if isinstance(self.rig, FibrilMount) and sample.diameter_m and sample.length_m:
                    self.rig.mount(sample.diameter_m, sample.length_m)  # the twin: this sample's fibril
                rig_info = self.rig.describe()
                rig_info["calibration_in_use"] = planned.calibration
                if planned.admission is not None:
                    rig_info["admission"] = planned.admission
                if planned.note:
                    rig_info["controller_note"] = planned.note
                assert sample.length_m  # the planner refuses a sample without one
                plan = LoopPlan(ctrl, program, StrainReference(sample.length_m, kc),
                                monitor=LimitMonitor(self._limits(protocol), self.rig.period_s),
                                rupture=RuptureDetector())
                n_ticks = plan.n_ticks(self.rig.period_s)
                proto_doc = protocol.model_dump(mode="json")
                run = Run(
                    sample_id=sample.id, kind=protocol.kind, status=RunStatus.PENDING.value,
                    controller_kind=controller.kind.value, protocol=proto_doc,
                    controller=controller.model_dump(mode="json"), rig=rig_info, sample_snapshot=sample_snapshot(sample),
                    columns=list(COLUMNS), period_s=self.rig.period_s, expected_ticks=n_ticks, stored_ticks=0,
                )
                s.add(run)
                s.commit()
                run_id = run.id
            self._active = _Active(run_id, protocol.kind, proto_doc, n_ticks, sample_snapshot(sample), kc,
                                   program, self.rig.period_s)
            self.loop.submit(StartRun(run_id, plan, protocol.on_limit, self.safety.retract_m_per_s))
        return run_id

    def _limits(self, protocol: AnyProtocol) -> SafetyLimits:
        lim = self.rig.limits
        force = lim.force_max_n if protocol.force_limit_uN is None else min(lim.force_max_n, protocol.force_limit_uN * N_PER_UN)
        strain = self.safety.strain_max
        if protocol.strain_limit_pct is not None:
            strain = min(strain, protocol.strain_limit_pct / PCT_PER_FRACTION)
        return SafetyLimits(force_max_n=force, x_min_m=lim.x_min_m, x_max_m=lim.x_max_m, strain_max=strain,
                            sensor_range_n=lim.force_max_n * 1.5, slew_max_m_per_s=self.safety.slew_max_m_per_s,
                            stuck_ticks=self.safety.stuck_ticks)

    def abort(self, run_id: int, reason: str = "aborted by the operator") -> None:
        """Ask the loop to end `run_id` as aborted (409 if it is not the active run)."""
        with self.sessions() as s:
            run = s.get(Run, run_id)
            if run is None:
                raise NotFound(f"run {run_id} does not exist")
            status = RunStatus(run.status)
        active = self._active
        if active is None or active.run_id != run_id:
            raise Conflict(f"run {run_id} is {status.value}, not running")
        self.loop.submit(AbortRun(run_id, reason))

    def estop(self, reason: str = "e-stop") -> None:
        """Hold the piezo where it is within a tick; any run ends aborted."""
        self.loop.submit(EStop(reason, time.monotonic_ns()))

    def rearm(self) -> None:
        if self.loop.state not in (RigState.ESTOPPED, RigState.FAULT):
            raise Conflict(f"the rig is {self.loop.state.value}; only an e-stopped or faulted rig is re-armed")
        self.loop.submit(Rearm())

    # -- the recorder thread ---------------------------------------------------------------
    def _record(self) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                self._drain_events()
                self._flush()
            except Exception:  # noqa: BLE001 — the recorder must outlive a bad cycle
                log.exception("recorder cycle failed")
            if self._active is not None:
                gc.collect(0)
            self._stop.wait(max(0.0, self.writer_interval_s - (time.monotonic() - t0)))
        self._drain_events()
        self._flush()

    def _drain_events(self) -> None:
        events = self.loop.events
        while events:
            self._on_event(events.popleft())

    def _on_event(self, ev: LoopEvent) -> None:
        active = self._active
        if ev.kind is EventKind.STARTED and active is not None and active.run_id == ev.run_id:
            active.ring_start = ev.ring_head
            self.last_start_position_m = ev.data.get("x_p0_m")
            self._set_status(ev.run_id, RunStatus.RUNNING, event=("started", 0, "", ev.data), started=True)
            self.feed.run_started(ev.run_id, ev.ring_head)
            self.publish({"type": "run", "event": "started", "run_id": ev.run_id, "kind": active.kind,
                          "expected_ticks": active.expected, "ring_start": ev.ring_head})
        elif ev.kind is EventKind.ENDED and active is not None and active.run_id == ev.run_id:
            self._flush(until=ev.ring_head)
            self._finish(active, RunStatus(ev.status or "completed"), ev.reason, ev.data)
        elif ev.kind is EventKind.REJECTED and active is not None and active.run_id == ev.run_id:
            self._set_status(ev.run_id, RunStatus.FAILED, reason=ev.reason, event=("rejected", 0, ev.reason or "", {}))
            self._clear_active()
            self.publish({"type": "run", "event": "failed", "run_id": ev.run_id, "reason": ev.reason})
        elif ev.kind in (EventKind.ESTOP, EventKind.REARMED, EventKind.FAULT, EventKind.REARM_FAILED):
            if ev.kind in (EventKind.FAULT, EventKind.REARM_FAILED):
                self.last_fault = ev.reason
            elif ev.kind is EventKind.REARMED:
                self.last_fault = None
            self.publish({"type": "rig", "event": ev.kind.value, "reason": ev.reason, **ev.data})

    def _flush(self, until: int | None = None) -> None:
        active = self._active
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

    def _store_chunk(self, active: _Active, rows: NDArray[np.float64]) -> None:
        n = rows.shape[0]
        blob = chunks.pack(rows)
        with self.sessions() as s:
            s.add(RunChunk(run_id=active.run_id, seq0=active.written, n=n, data=blob))
            s.execute(update(Run).where(Run.id == active.run_id).values(stored_ticks=active.written + n))
            s.commit()
        active.written += n

    def _finish(self, active: _Active, status: RunStatus, reason: str | None, data: dict[str, Any] | None = None) -> None:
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
            self._clear_active()
        self.publish({"type": "run", "event": status.value, "run_id": active.run_id, "reason": reason,
                      "outcome": (data or {}).get("outcome"),
                      "stored_ticks": int(rows.shape[0]) if rows is not None else active.written})

    def _store_end(self, active: _Active, status: RunStatus, reason: str | None,
                   data: dict[str, Any]) -> NDArray[np.float64]:
        outcome = data.pop("outcome", None)
        controller_report = data.pop("controller", None)
        rows = read_rows(self.sessions, active.run_id)
        results = _guarded(f"run {active.run_id}: results", run_results, rows)
        results["analysis"] = _guarded(f"run {active.run_id}: analysis", analyze_run, active.kind, active.protocol,
                                       rows, active.sample, active.kc_n_per_m)
        if outcome == "ruptured":
            results["rupture"] = _guarded(f"run {active.run_id}: rupture figures", _rupture_results, rows, data)
        elif outcome in ("limit", "estop", "fault"):
            results["stop"] = data
        if controller_report is not None:
            results["controller"] = controller_report
        timing = _guarded(f"run {active.run_id}: timing", timing_figures, rows, self.rig.period_s)
        timing["priority"] = dict(self.loop.priority)
        timing["console_priority"] = dict(self.process_priority)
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
            s.add(RunEvent(run_id=run.id, seq=int(rows.shape[0]), kind=status.value, message=reason or ""))
            s.commit()
        return rows

    def _clear_active(self) -> None:
        with self._idle:
            self._active = None
            self._idle.notify_all()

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


def _rupture_results(rows: NDArray[np.float64], data: dict[str, Any]) -> dict[str, Any]:
    """Rupture force and strain: the peak force in the ticks before the drop was detected, and its strain."""
    from ..loop import COL

    seq = int(data.get("seq", rows.shape[0] - 1))
    lo = max(0, seq - 10)
    window = rows[lo:seq + 1]
    if window.shape[0] == 0:
        return {"seq": seq}
    j = int(np.argmax(window[:, COL["f_n"]]))
    return {
        "seq": seq, "t_s": float(window[j, COL["t_s"]]), "detected_t_s": float(rows[min(seq, rows.shape[0] - 1), COL["t_s"]]),
        "force_n": float(window[j, COL["f_n"]]), "strain": float(window[j, COL["strain"]]),
    }


def read_rows(sessions: sessionmaker[Session], run_id: int) -> NDArray[np.float64]:
    """Every stored tick of a run, in order; raises if the chunks leave a gap."""
    with sessions() as s:
        blobs = s.execute(select(RunChunk.seq0, RunChunk.n, RunChunk.data).where(RunChunk.run_id == run_id)
                          .order_by(RunChunk.seq0)).all()
    parts = []
    expect = 0
    for seq0, n, data in blobs:
        if seq0 != expect:
            raise RuntimeError(f"run {run_id}: stored ticks jump from {expect} to {seq0}")
        part = chunks.unpack(data, NCOL)
        if part.shape[0] != n:
            raise RuntimeError(f"run {run_id}: chunk at {seq0} holds {part.shape[0]} ticks, not {n}")
        parts.append(part)
        expect += n
    return np.concatenate(parts) if parts else np.empty((0, NCOL))
