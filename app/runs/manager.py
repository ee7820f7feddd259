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

from sqlalchemy import or_, select
from sqlalchemy.orm import Session, sessionmaker

from controller import ControllerSettings
from controller.safety import LimitMonitor, RuptureDetector, SafetyLimits
from controller.stability import fibril_stiffness_n_per_m
from hardware import FibrilMount

from .. import calibrations

from ..errors import Conflict, NotFound, Unprocessable
from ..loop import (
    COLUMNS,
    AbortRun,
    EStop,
    FindSlack,
    HoldRun,
    Loop,
    LoopPlan,
    Move,
    Rearm,
    ResumeRun,
    RigInfo,
    RigState,
    Ring,
    StartRun,
    StrainReference,
    Tare,
    Unload,
    approach_ticks_for,
)
from ..protocols import AnyProtocol
from ..storage.models import Run, RunChunk, RunEvent, Sample, utcnow
from ..units import N_PER_UN, PCT_PER_FRACTION
from .data import read_rows
from .planner import RigOpDefaults, RunPlanner, SafetyDefaults, controller_for_rig, sample_snapshot
from .recorder import ActiveRun, LiveFeed, Recorder, RunSlot
from .state import RunStatus

__all__ = ["LiveFeed", "RunManager", "SafetyDefaults", "controller_for_rig", "read_rows", "sample_snapshot"]

log = logging.getLogger(__name__)


def _finite_or_none(v: float) -> float | None:
    return v if v == v and abs(v) != float("inf") else None


def strain_reference(sample: Sample, kc_n_per_m: float) -> tuple[StrainReference, dict[str, Any]]:
    """Where a run on `sample` measures strain from, and what the run stores of it: the sample's measured slack
    (position and length L0) when it has one, else the run's own start with the measured length."""
    assert sample.length_m
    if sample.slack_x_p_m is not None and sample.slack_length_m:
        return (StrainReference(sample.slack_length_m, kc_n_per_m, sample.slack_x_p_m),
                {"kind": "slack", "slack_x_p_m": sample.slack_x_p_m, "length_m": sample.slack_length_m,
                 "uncertainty_m": sample.slack_length_sd_m,
                 "found_at": sample.slack_found_at.isoformat() if sample.slack_found_at else None})
    return (StrainReference(sample.length_m, kc_n_per_m),
            {"kind": "run_start", "length_m": sample.length_m,
             "note": "strain from the piezo position and force at this run's start (the sample has no measured slack)"})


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
        ops: RigOpDefaults | None = None,
    ) -> None:
        self.rig_name = rig_name
        self.ops = ops or RigOpDefaults()
        """The rig operations' defaults and bounds (SI)."""
        self.mounted_sample_id: int | None = None
        """The sample on the rig as far as the console knows: that of the latest run or find slack."""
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
        self.recorder.rig_name = rig_name
        self.held_by: int | None = None
        """Id of the queue that holds the rig; starts from elsewhere get 409 while it is set."""
        self._estop_sent = False
        """An e-stop was sent and no re-arm since: nothing starts, even before the loop has taken it."""
        self.estop_listeners: list[Callable[[str], None]] = []
        """Called (with the reason) on each e-stop, after the loop has been told: the queue pauses here."""

    # -- lifecycle -------------------------------------------------------------------------
    def recover(self) -> list[int]:
        """Mark this rig's runs left pending or running by an earlier process as interrupted; returns their ids.

        Runs of other rigs in a shared database are theirs to recover (they may be running right now)."""
        with self.sessions() as s:
            stale = s.scalars(select(Run).where(Run.status.in_([RunStatus.PENDING.value, RunStatus.RUNNING.value]),
                                                or_(Run.rig_name == self.rig_name, Run.rig_name.is_(None)))).all()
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
        held = bool(a.holds and a.holds[-1][1] is None)
        t_prog = (k - a.approach_ticks) * a.period_s
        phase = "approach" if t_prog < 0 else "held" if held else a.program.phase(t_prog)
        return {"id": run_id, "elapsed_s": t, "total_s": a.expected * a.period_s, "elapsed_ticks": k,
                "expected_ticks": a.expected, "phase": phase, "held": held, "kind": a.kind,
                "sample": {"id": a.sample.get("id"), "label": a.sample.get("label")}, "protocol": a.protocol,
                "controller": a.controller}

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
            self._require_loop()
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
                strain, rig_info["strain_reference"] = strain_reference(sample, kc)
                rate = self.approach_rate_n_per_s(sample)
                f_now = self.loop.latest[0]
                # The gentle start ramps the force to the first setpoint; a strain-controlled programme starts from
                # the extension at rest by its own shaped reference.
                strain_mode = planned.controller_kind == "strain"
                approach = 0 if strain_mode else approach_ticks_for(f_now, program, rate, self.rig.period_s)
                rig_info["approach"] = None if strain_mode else {"rate_n_per_s": rate, "ticks": approach, "from_n": _finite_or_none(f_now),
                                        "to_n": program.value(0.0),
                                        "note": "from the force at the start to the first setpoint by a ramp"}
                rig_info["tare"] = self.recorder.tare_snapshot()
                plan = LoopPlan(ctrl, program, strain,
                                monitor=LimitMonitor(self._limits(protocol), self.rig.period_s),
                                rupture=RuptureDetector(), approach_ticks=approach)
                n_ticks = plan.n_ticks(self.rig.period_s)
                proto_doc = protocol.model_dump(mode="json")
                run = Run(
                    sample_id=sample.id, kind=protocol.kind, status=RunStatus.PENDING.value, rig_name=self.rig_name,
                    controller_kind=planned.controller_kind, protocol=proto_doc,
                    controller=planned.controller_document(), rig=rig_info, sample_snapshot=sample_snapshot(sample),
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
                self.mounted_sample_id = sample.id
            self.slot.active = ActiveRun(run_id, protocol.kind, proto_doc, n_ticks, sample_snapshot(sample), kc,
                                         program, self.rig.period_s, calibration=planned.calibration,
                                         controller=planned.controller_kind, approach_ticks=plan.approach_ticks)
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

    def _require_loop(self) -> None:
        """A loop that is gone takes nothing: say so, and what brings it back, instead of "re-arm"."""
        if not self.loop.is_alive():
            raise Conflict("the control loop is not running (see GET /api/health for why); restart the console "
                           "(fibril serve) to start it again: a re-arm cannot")

    def rearm(self) -> None:
        """Leave the e-stopped or fault state; returns once the loop has tried (it may stay in FAULT, saying why)."""
        self._require_loop()
        if self.loop.state not in (RigState.ESTOPPED, RigState.FAULT):
            raise Conflict(f"the rig is {self.loop.state.value}; only an e-stopped or faulted rig is re-armed")
        self._estop_sent = False
        self.loop.submit(Rearm())
        self._until_taken()

    # -- pause and hold ---------------------------------------------------------------------
    def hold(self, run_id: int) -> None:
        """Hold the running test's present force command; its programme's clock stops (a `hold` event)."""
        self._active_or_conflict(run_id)
        self.loop.submit(HoldRun(run_id))
        self._until_taken()

    def resume(self, run_id: int) -> None:
        """Let a held test's programme go on."""
        self._active_or_conflict(run_id)
        self.loop.submit(ResumeRun(run_id))
        self._until_taken()

    def _active_or_conflict(self, run_id: int) -> None:
        with self.sessions() as s:
            run = s.get(Run, run_id)
            if run is None:
                raise NotFound(f"run {run_id} does not exist")
            status = run.status
        active = self.slot.active
        if active is None or active.run_id != run_id or self.loop.active_run_id != run_id:
            raise Conflict(f"run {run_id} is {status}, not running")

    # -- the rig's operations between runs ----------------------------------------------------
    def _free_or_conflict(self, what: str) -> None:
        """409 with the reason unless the rig is idle and nothing holds it (the caller holds `_lock`)."""
        if self._estop_sent:
            raise Conflict(f"the rig is e-stopped; re-arm it before {what}")
        if self.held_by is not None:
            raise Conflict(f"the rig is held by queue {self.held_by}; pause or cancel it before {what}")
        if self.slot.active is not None:
            raise Conflict(f"run {self.slot.active.run_id} holds the rig; abort it or wait until it ends before {what}")
        state = self.loop.state
        if state is not RigState.IDLE:
            raise Conflict(f"the rig is {state.value}; wait until it is idle (or re-arm it) before {what}")

    def _check_free(self, what: str) -> None:
        with self._lock:
            self._free_or_conflict(what)

    def _operate(self, name: str, command: Move | Unload | Tare | FindSlack, what: str,
                 context: dict[str, Any] | None = None) -> dict[str, Any]:
        with self._lock:
            self._free_or_conflict(what)
            op = self.recorder.begin_operation(name, context or {})
            self.loop.submit(command)
            self._until_taken()
        return op

    def _position(self) -> float:
        f, x = self.loop.latest
        if x != x:
            raise Conflict("the rig has not been read yet; wait for the loop to tick")
        return x

    def jog(self, dx_m: float | None, to_m: float | None, speed_m_per_s: float | None) -> dict[str, Any]:
        """Move the piezo by `dx_m` or to `to_m` at a bounded speed, stopping at the travel's ends or the force bound."""
        self._check_free("jogging")
        x = self._position()
        target = to_m if to_m is not None else x + (dx_m or 0.0)
        lim = self.rig.limits
        cmd = Move("jog", target, speed_m_per_s or self.ops.jog_m_per_s, lim.force_max_n)
        return self._operate("jog", cmd, "jogging")

    def return_to(self, to: str | None, speed_m_per_s: float | None) -> dict[str, Any]:
        """Back to the mounted sample's slack position (`to="slack"`) or the last run's start position (`"run_start"`);
        without `to`, the slack position if the sample has one, else the run's start."""
        self._check_free("returning")
        slack = None
        if self.mounted_sample_id is not None:
            with self.sessions() as s:
                sample = s.get(Sample, self.mounted_sample_id)
                if sample is not None and sample.slack_x_p_m is not None:
                    slack = (sample.slack_x_p_m, sample.label)
        start = self.last_start_position_m
        if to == "slack" or (to is None and slack is not None):
            if slack is None:
                raise Conflict("no slack position is known for the sample on the rig; find its slack first "
                               "(POST /api/samples/{id}/find-slack) or return to the run's start (to: run_start)")
            target, where = slack[0], f"the slack position of sample {slack[1]!r}"
        else:
            if start is None:
                raise Conflict("no run has started since the console started, and no slack position is known: "
                               "nothing to return to; jog instead")
            target, where = start, "the last run's start position"
        cmd = Move("return", target, speed_m_per_s or self.ops.return_m_per_s, self.rig.limits.force_max_n)
        return self._operate("return", cmd, "returning", {"to": where})

    def unload(self, target_n: float, rate_n_per_s: float | None) -> dict[str, Any]:
        """The force to `target_n` under force control at a bounded rate, then hold there."""
        self._check_free("unloading")
        o = self.ops
        kc = self._kc()
        k = kc
        sample = self._mounted()
        if sample is not None and sample.diameter_m and sample.length_m:
            k_f = fibril_stiffness_n_per_m(sample.diameter_m, sample.length_m, self.safety.modulus_range_pa[1])
            k = 1.0 / (1.0 / kc + 1.0 / k_f)  # the stiffest the loop may meet: fibril and cantilever in series
        period = self.rig.period_s
        cmd = Unload(target_n, rate_n_per_s or o.unload_n_per_s, o.unload_loop_gain / k, o.unload_max_m_per_s,
                     o.unload_tolerance_n, o.unload_settle_ticks, int(round(o.unload_timeout_s / period)),
                     self.rig.limits.force_max_n)
        return self._operate("unload", cmd, "unloading", {"gain_m_per_n": cmd.gain_m_per_n, "stiffness_n_per_m": k})

    def tare(self, n_ticks: int | None) -> dict[str, Any]:
        """Average the force over `n_ticks` at rest; its mean becomes the zero of every later reading."""
        o = self.ops
        cmd = Tare(n_ticks or o.tare_ticks, o.tare_max_std_n, o.tare_max_drift_n, o.tare_max_offset_n)
        op = self._operate("tare", cmd, "taring")
        # Short (n ticks): answered when it ends, a refusal as 409 with the figures that refused it.
        deadline = time.monotonic() + cmd.n_ticks * self.rig.period_s + 2.0
        while time.monotonic() < deadline:
            now = self.recorder.operation
            if now is not None and now.get("id") == op["id"] and now["status"] != "running":
                if now["status"] != "done":
                    raise Conflict(f"tare refused: {now['reason']}")
                return now
            time.sleep(0.01)
        return op

    def find_slack(self, sample_id: int, length_at_m: float | None, backoff_m: float | None,
                   speed_m_per_s: float | None, max_travel_m: float | None) -> dict[str, Any]:
        """Approach from slack until the averaged force rises above the noise, back off; the recorder stores the
        slack position and length on the sample when the loop reports it."""
        self._check_free("finding the slack")
        o = self.ops
        with self.sessions() as s:
            sample = s.get(Sample, sample_id)
            if sample is None:
                raise NotFound(f"sample {sample_id} does not exist")
            if not sample.length_m:
                raise Unprocessable(("body", "sample_id"), f"sample {sample.label!r} has no measured length; set "
                                    "length_um (measured under the microscope) before finding its slack")
            length_m, diameter_m, label = sample.length_m, sample.diameter_m, sample.label
        self._check_free("finding the slack")
        if isinstance(self.rig, FibrilMount) and diameter_m:
            self.rig.mount(diameter_m, length_m)  # the twin: this sample's fibril
        self.mounted_sample_id = sample_id
        cmd = FindSlack(sample_id, backoff_m or o.slack_backoff_m, speed_m_per_s or o.slack_m_per_s,
                        o.slack_baseline_ticks, o.slack_window_ticks, o.slack_k_sigma, o.slack_min_threshold_n,
                        max_travel_m or o.slack_max_travel_m)
        start = self._position()
        context = {"sample_id": sample_id, "label": label, "length_m": length_m,
                   "length_at_m": start if length_at_m is None else length_at_m,
                   "length_at": "where the search started" if length_at_m is None else "given"}
        return self._operate("find_slack", cmd, "finding the slack", context)

    def _mounted(self) -> Sample | None:
        if self.mounted_sample_id is None:
            return None
        with self.sessions() as s:
            sample = s.get(Sample, self.mounted_sample_id)
            if sample is not None:
                s.expunge(sample)
            return sample

    def _kc(self) -> float:
        with self.sessions() as s:
            kc, _ = calibrations.snapshot(s, self.rig_name, self.rig.describe())
        return kc

    def approach_rate_n_per_s(self, sample: Sample) -> float:
        """The gentle start's rate: the sample's stiffness at the middle of the modulus range times the approach
        speed, within the defaults' bounds (the default rate for a sample without a geometry)."""
        o = self.ops
        if not (sample.diameter_m and sample.length_m):
            return o.approach_default_n_per_s
        e_lo, e_hi = self.safety.modulus_range_pa
        k = fibril_stiffness_n_per_m(sample.diameter_m, sample.length_m, (e_lo * e_hi) ** 0.5)
        return min(max(k * o.approach_m_per_s, o.approach_min_n_per_s), o.approach_max_n_per_s)

    def _until_taken(self, timeout_s: float = 0.5) -> None:
        """Wait (on this API thread, never the loop's) until the loop has taken every command sent, so an answer
        shows the state the command left; a loop that does not take it in time is the watchdog's to report."""
        deadline = time.monotonic() + timeout_s
        while self.loop.pending_commands and time.monotonic() < deadline:
            time.sleep(0.0005)
