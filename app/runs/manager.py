"""Run orchestration: start, abort, e-stop and re-arm, and the queue's hold on the rig.

The API threads call `start`/`abort`/`estop`; they build the test (controller filters are
discretised here, never on the loop thread) and hand it to the loop through its command queue.
The recorder (`app.runs.recorder`) stores what the loop does.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from controller import ControllerSettings
from controller.safety import LimitMonitor, RuptureDetector, SafetyLimits
from hardware import FibrilMount

from ..errors import Conflict, NotFound
from ..loop import (
    COLUMNS,
    AbortRun,
    EStop,
    Loop,
    LoopPlan,
    Rearm,
    RigInfo,
    RigState,
    Ring,
    StartRun,
    StrainReference,
)
from ..protocols import AnyProtocol
from ..storage.models import Run, RunChunk, RunEvent, utcnow
from ..units import N_PER_UN, PCT_PER_FRACTION
from .planner import RunPlanner, SafetyDefaults, controller_for_rig, sample_snapshot
from .data import read_rows
from .recorder import ActiveRun, LiveFeed, Recorder, RunSlot
from .state import RunStatus

__all__ = ["LiveFeed", "RunManager", "SafetyDefaults", "controller_for_rig", "read_rows", "sample_snapshot"]

log = logging.getLogger(__name__)


class RunManager:
    """Starts, aborts and e-stops runs on the loop; its recorder stores them."""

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
        self.safety = safety or SafetyDefaults()
        self.planner = RunPlanner(rig, self.safety, rig_name)
        """Validates every run request (manual or queued) into a plan."""
        self.sessions = sessions
        self.rig = rig
        self.loop = loop
        self.ring = ring
        self._lock = threading.Lock()
        self.slot = RunSlot()
        self.recorder = Recorder(sessions, loop, ring, feed, self.slot, rig.period_s, writer_interval_s)
        self.held_by: int | None = None
        """Id of the queue that holds the rig; starts from elsewhere get 409 while it is set."""
        self._estop_sent = False
        """An e-stop was sent and no re-arm since: nothing starts, even before the loop has taken it."""
        self.estop_listeners: list[Callable[[str], None]] = []
        """Called (with the reason) on each e-stop, after the loop has been told: the queue pauses here."""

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
        self.recorder.start()

    def shutdown(self, timeout_s: float = 5.0) -> None:
        """End an active run cleanly (aborted, every tick flushed), then stop recording."""
        active = self.slot.active
        if active is not None:
            self.loop.submit(AbortRun(active.run_id, "the console was shut down"))
            self.wait_idle(timeout_s)
        self.recorder.stop(timeout_s)

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until no run is active."""
        return self.slot.wait_idle(timeout_s)

    @property
    def last_fault(self) -> str | None:
        """Why the rig went to FAULT (from the loop's events), None once re-armed."""
        return self.recorder.last_fault

    @property
    def last_start_position_m(self) -> float | None:
        """Piezo position where the last run started [m] (where a queue retracts to)."""
        return self.recorder.last_start_position_m

    @property
    def process_priority(self) -> dict[str, Any]:
        """How the console's threads are scheduled (stored with each run's timing)."""
        return self.recorder.console_priority

    @process_priority.setter
    def process_priority(self, value: dict[str, Any]) -> None:
        self.recorder.console_priority = value

    @property
    def active_run_id(self) -> int | None:
        a = self.slot.active
        return a.run_id if a else None

    def progress(self) -> dict[str, Any] | None:
        """The running test's progress (display units), None when no test runs on the loop."""
        a = self.slot.active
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
        a = self.slot.active
        return a.sample.get("length_m") if a is not None else None

    # -- requests from the API -------------------------------------------------------------
    def start(
        self,
        sample_id: int,
        protocol: AnyProtocol | None,
        protocol_id: int | None,
        controller: ControllerSettings,
        queue_id: int | None = None,
        allow_ruptured: bool = False,
    ) -> int:
        """Create a run and start it on the rig; returns its id."""
        with self._lock:
            if self._estop_sent:
                raise Conflict("the rig is e-stopped; re-arm it before starting a run")
            if self.held_by is not None and queue_id != self.held_by:
                raise Conflict(f"the rig is held by queue {self.held_by}; pause or cancel it to start a run by hand")
            if self.slot.active is not None:
                raise Conflict(f"the rig is busy with run {self.slot.active.run_id}; abort it or wait until it ends")
            if self.loop.state is not RigState.IDLE:
                raise Conflict(f"the rig is {self.loop.state.value}; re-arm it before starting a run")
            with self.sessions() as s:
                planned = self.planner.plan(s, sample_id, protocol, protocol_id, controller, allow_ruptured=allow_ruptured)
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
                if planned.override is not None:
                    by = planned.override["ruptured_run_id"]
                    s.add(RunEvent(run=run, seq=0, kind="override", data=planned.override,
                                   message=f"started with allow_ruptured on sample {sample.label!r}, marked ruptured "
                                   f"{f'in run {by}' if by is not None else 'by the operator'}"))
                s.commit()
                run_id = run.id
            self.slot.active = ActiveRun(run_id, protocol.kind, proto_doc, n_ticks, sample_snapshot(sample), kc,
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
        active = self.slot.active
        if active is None or active.run_id != run_id:
            raise Conflict(f"run {run_id} is {status.value}, not running")
        self.loop.submit(AbortRun(run_id, reason))

    def estop(self, reason: str = "e-stop") -> None:
        """Hold the piezo where it is within a tick; any run ends aborted; open queues pause.
        Returns once the loop has taken it."""
        self._estop_sent = True
        self.loop.submit(EStop(reason, time.monotonic_ns()))
        for listener in self.estop_listeners:
            try:
                listener(reason)
            except Exception:  # noqa: BLE001 — the e-stop itself has gone out; a listener's failure must not hide that
                log.exception("e-stop listener failed")
        self._until_taken()

    def rearm(self) -> None:
        """Leave the e-stopped or fault state; returns once the loop has tried (it may stay in FAULT, saying why)."""
        if self.loop.state not in (RigState.ESTOPPED, RigState.FAULT):
            raise Conflict(f"the rig is {self.loop.state.value}; only an e-stopped or faulted rig is re-armed")
        self._estop_sent = False
        self.loop.submit(Rearm())
        self._until_taken()

    def _until_taken(self, timeout_s: float = 0.5) -> None:
        """Wait (on this API thread, never the loop's) until the loop has taken every command sent, so an answer
        shows the state the command left; a loop that does not take it in time is the watchdog's to report."""
        deadline = time.monotonic() + timeout_s
        while self.loop.pending_commands and time.monotonic() < deadline:
            time.sleep(0.0005)
