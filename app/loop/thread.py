"""The real-time control loop thread.

Runs at a fixed period with absolute deadlines (t0 + k·T, never re-anchored to the actual
wake-up). Each tick: read the rig, step the active test's command generator and controller,
command the rig, append the tick to the ring. When no test runs it keeps reading the rig and
holding the piezo, so the live view shows the force at rest.

A rig with a sample clock of its own (`ClockPaced`, a DAQ in hardware-timed single point) paces
the loop instead: no host sleep, the tick's one read waits for the clock edge, and the tick's
lateness is the rig's. The host's clock and the device's differ by tens of ppm, so pacing by
both would miss a sample every few tens of seconds or fall behind for good. Every tick reads
the rig exactly once, run start and run end included. After a rig fault the loop reads
nothing and falls back to host deadlines until a re-arm.

The thread talks to the rest of the console only through two deques (append and popleft are
atomic under the GIL, so nothing here takes a lock): `commands` in, `events` out, and a small
`LoopStatus` block it overwrites every tick (heartbeat, tick count, rig state, the active run and
its progress, the force and position at rest). It never does I/O, never waits for another
thread, and allocates only small tuples. The same thread runs inside the console process or in a
process of its own (`app.loop.process`), where the status block and the ring live in shared memory.
"""

from __future__ import annotations

import gc
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from controller.safety import OK, REASONS, RUPTURE, UNTRUSTED
from hardware import ClockPaced, Recovering, Rig

from .columns import COL
from .messages import (
    AbortRun,
    Command,
    EStop,
    EventKind,
    Fault,
    FindSlack,
    HoldRun,
    LoopEvent,
    Move,
    Rearm,
    ResumeRun,
    Retract,
    RigOperation,
    StartRun,
    Tare,
    Unload,
)
from .ops import FindSlackOp, MoveOp, RigOp, TareOp, UnloadOp
from .ring import Ring
from .status import NO_RUN, STATES, LoopStatus, RigState, StatusReadings
from .tick import ClosedLoop

SPIN_NS = 60_000
"""The last stretch before a deadline is spun, not slept: sleep wakes up late (p50 ≈ 23 µs, p99
50–130 µs at SCHED_FIFO on these VMs). The loop sleeps until this long before each deadline, then
spins on the clock to it (`FIBRIL_LOOP_SPIN_US` overrides it; 0 sleeps all the way); a longer spin
costs more CPU. Measurements: docs/realtime-loop.md, benchmarks/RESULTS.md."""


class LoopThread(StatusReadings, threading.Thread):
    """The dedicated control thread."""

    def __init__(
        self, rig: Rig, ring: Ring, period_s: float, realtime_priority: bool = True, status: LoopStatus | None = None,
        fifo_priority: int = 80, spin_ns: int | None = None, events: deque[LoopEvent] | None = None,
        clock: Callable[[], int] = time.monotonic_ns, sleep: Callable[[float], None] = time.sleep,
        open_error: str | None = None,
    ) -> None:
        """`clock` [ns] and `sleep` [s] are the host's; a test may give a simulated pair (with spin_ns=0).

        `open_error`: why the rig did not open. The loop then starts in FAULT saying so, touches the rig
        not at all, and a re-arm opens it."""
        super().__init__(name="fibril-loop", daemon=True)
        self.rig = rig
        self.ring = ring
        self.period_s = period_s
        self.period_ns = int(round(period_s * 1e9))
        self.realtime_priority = realtime_priority
        self.fifo_priority = fifo_priority
        self.spin_ns = SPIN_NS if spin_ns is None else spin_ns
        self.commands: deque[Command] = deque()
        self.events: deque[LoopEvent] = deque() if events is None else events
        self.status = status or LoopStatus()
        self.status.init()
        self._state = RigState.IDLE
        self._active_run_id: int | None = None
        self._active: ClosedLoop | None = None
        self._start: StartRun | None = None
        self._retract_target = float("nan")
        self._retract_step = 0.0
        self._op: RigOp | None = None
        """the rig operation (jog, return, unload, tare, find slack) the idle ticks step, None when there is none."""
        self._force_offset = 0.0
        """the tare [N]: subtracted from every force read."""
        self._fault_reason: str | None = None
        self._rig_broken = False
        """set by an exception from the rig: the loop then stops touching it until a re-arm succeeds."""
        self.last_fault: str | None = None
        """why the rig went to FAULT last (None once re-armed)."""
        self.priority: dict[str, Any] = {"requested": realtime_priority, "granted": False, "detail": "not started"}
        self._quit = False
        self._hold_x = float("nan")
        self._last_reading = (0.0, float("nan"))
        """(force [N], position [m]) of the latest tick's read: a run starting in the next tick takes its zero from it."""
        self._io_done = False
        """The tick's one read and command were done already (by a re-arm)."""
        self._clock_at_start: dict[str, int] | None = None
        """A clock-paced rig's counts when the active run started."""
        self._clock = clock
        self._sleep = sleep
        self._clock_paced = isinstance(rig, ClockPaced)
        self._open_error = open_error
        self._unopened = open_error is not None
        """The rig never opened: a re-arm opens it (instead of resynchronising it)."""
        if open_error is not None:
            self._rig_broken = True
            self.last_fault = open_error
            self._state = RigState.FAULT
            self.status.fields.state = STATES.index(RigState.FAULT)
        self.epoch_ns = 0  # deadline of tick 0 on CLOCK_MONOTONIC [ns]; tick k is due at epoch_ns + k·period
        self._ready = threading.Event()

    # -- state, written through to the status block -------------------------------------------
    @property
    def state(self) -> RigState:
        return self._state

    @state.setter
    def state(self, value: RigState) -> None:
        self._state = value
        self.status.fields.state = STATES.index(value)

    @property
    def active_run_id(self) -> int | None:
        return self._active_run_id

    @active_run_id.setter
    def active_run_id(self, value: int | None) -> None:
        self._active_run_id = value
        self.status.fields.active_run_id = NO_RUN if value is None else value

    @property
    def pending_commands(self) -> int:
        """Commands submitted that the loop has not handled yet."""
        return len(self.commands)

    # -- control from other threads --------------------------------------------------------
    def submit(self, command: Command) -> None:
        """Queue a command; the loop takes it at its next tick (an e-stop is stamped with the tick count, to report its latency)."""
        if type(command) is EStop:
            command = replace(command, queued_tick=self.status.ticks)
        self.commands.append(command)

    def shutdown(self, timeout: float = 2.0) -> None:
        """Stop the thread (the rig is left holding)."""
        self._quit = True
        if self.is_alive():
            self.join(timeout)

    def wait_ready(self, timeout: float = 5.0) -> bool:
        return self._ready.wait(timeout)

    def request_fault(self, reason: str) -> None:
        """The loop stalled: end any run as failed at the next tick and stay in FAULT."""
        self._fault_reason = reason

    def trip(self, reason: str) -> None:
        """From the watchdog: stop commanding the rig now (whatever the loop is stuck in), then fault."""
        self.rig.stop()
        self.request_fault(reason)

    # -- the thread ------------------------------------------------------------------------
    def _set_priority(self) -> None:
        if not self.realtime_priority:
            self.priority = {"requested": False, "granted": False, "detail": "not requested"}
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.fifo_priority))
            self.priority = {"requested": True, "granted": True, "detail": f"SCHED_FIFO {self.fifo_priority}"}
        except (PermissionError, OSError, AttributeError) as exc:
            self.priority = {"requested": True, "granted": False, "detail": f"refused: {exc}"}

    def run(self) -> None:
        self._set_priority()
        spin_ns = self.spin_ns
        self.priority["spin_us"] = spin_ns / 1000
        rig = self.rig
        period_ns = self.period_ns
        clock = self._clock
        sleep = self._sleep
        if self._open_error is None:
            f, x = rig.read()
            rig.command(x)  # a whole tick's I/O: a clock-paced output wants a sample after every read
            self._hold_x = x
            self._last_reading = (f, x)
        else:
            self.events.append(LoopEvent(EventKind.FAULT, None, self.ring.head, clock(), reason=self._open_error))
        t0 = self.epoch_ns = clock() + period_ns
        self._ready.set()
        k = 0
        commands = self.commands
        st = self.status.fields
        clock_paced = self._clock_paced
        while not self._quit:
            deadline = t0 + k * period_ns
            if clock_paced and rig.paced_by_hardware and not self._rig_broken:  # type: ignore[attr-defined]
                now = clock()  # the tick's read waits for the rig's sample clock
            else:
                now = clock()
                remaining = deadline - now
                if remaining > spin_ns:
                    sleep((remaining - spin_ns) * 1e-9)
                while clock() < deadline:
                    pass
                now = clock()
            st.heartbeat_ns = now
            try:
                if commands:
                    self._handle_commands(now)
                if self._fault_reason is not None:
                    self._fault(now)
                active = self._active
                if active is not None:
                    code = active.tick((now - deadline) * 1e-9)
                    st.active_k = active.k
                    st.latest_force_n = active.last_f  # GET /api/rig shows the newest reading during a run too
                    st.latest_x_p_m = active.last_x
                    if code != OK:
                        self._stop_on_code(code, now)
                    elif active.done:
                        self._end_run("completed", None, now)
                elif self._io_done:
                    self._io_done = False
                elif not self._rig_broken:
                    f, x = rig.read()
                    f -= self._force_offset
                    op = self._op
                    if op is not None:
                        self._hold_x = op.tick(f, x, self._hold_x)
                        if op.done:
                            self._op_end(op, now)
                    elif self.state is RigState.RETRACTING:
                        self._retract_tick()
                    rig.command(self._hold_x)
                    self._last_reading = (f, x)
                    st.latest_force_n = f
                    st.latest_x_p_m = x
            except Exception as exc:  # noqa: BLE001 — a rig fault must never end the loop
                self._rig_fault(exc, k, now)
            k += 1
            st.ticks = k

    def _retract_tick(self) -> None:
        x, target, step = self._hold_x, self._retract_target, self._retract_step
        if abs(target - x) <= step:
            self._hold_x = target
            self.state = RigState.IDLE
        else:
            self._hold_x = x + step if target > x else x - step

    def _handle_commands(self, now: int) -> None:
        commands = self.commands
        st = self.status.fields
        while commands:
            cmd = commands[0]  # taken off the queue once handled: `pending_commands` counts it until then
            try:
                if isinstance(cmd, StartRun):
                    self._start_run(cmd, now)
                elif isinstance(cmd, AbortRun):
                    if self.active_run_id == cmd.run_id:
                        self._end_run("aborted", cmd.reason, now)
                elif isinstance(cmd, EStop):
                    self._estop(cmd, now)
                elif isinstance(cmd, Fault):
                    self._fault_reason = cmd.reason
                elif isinstance(cmd, Retract):
                    if self.state is RigState.IDLE and self._active is None:
                        self._retract_target = cmd.target_m
                        self._retract_step = cmd.rate_m_per_s * self.period_s
                        self.state = RigState.RETRACTING
                elif isinstance(cmd, (Move, Unload, Tare, FindSlack)):
                    self._start_op(cmd, now)
                elif isinstance(cmd, HoldRun):
                    self._hold_run(cmd.run_id, now)
                elif isinstance(cmd, ResumeRun):
                    self._resume_run(cmd.run_id, now)
                elif isinstance(cmd, Rearm):
                    if self.state in (RigState.ESTOPPED, RigState.FAULT):
                        self._rearm(now)
            finally:
                commands.popleft()
                st.commands_taken += 1

    _OP_STATES = {"jog": RigState.JOGGING, "return": RigState.RETURNING, "unload": RigState.UNLOADING,
                  "tare": RigState.TARING, "find_slack": RigState.FINDING_SLACK}

    def _start_op(self, cmd: RigOperation, now: int) -> None:
        """Take a rig operation while idle (built here, once); otherwise refuse it in an `OP_ENDED` event."""
        name = cmd.op if isinstance(cmd, Move) else "unload" if isinstance(cmd, Unload) else (
            "tare" if isinstance(cmd, Tare) else "find_slack")
        if self.state is not RigState.IDLE or self._active is not None or self._rig_broken:
            self.events.append(LoopEvent(EventKind.OP_ENDED, None, self.ring.head, now, status="refused",
                                         reason=f"the rig is {self.state.value}", data={"op": name}))
            return
        lim = self.rig.limits
        f, x = self._last_reading
        op: RigOp
        if isinstance(cmd, Move):
            op = MoveOp(cmd, self.period_s, lim.x_min_m, lim.x_max_m, self._hold_x)
        elif isinstance(cmd, Unload):
            op = UnloadOp(cmd, self.period_s, f)
        elif isinstance(cmd, Tare):
            op = TareOp(cmd, self._force_offset)
        else:
            op = FindSlackOp(cmd, self.period_s, lim.x_min_m, lim.x_max_m, self._hold_x, cmd.window_ticks)
            op.result["sample_id"] = cmd.sample_id
        self._op = op
        self.state = self._OP_STATES[name]

    def _op_end(self, op: RigOp, now: int, status: str | None = None, reason: str | None = None) -> None:
        self._op = None
        if op.name == "tare" and op.status == "done" and status is None:
            self._force_offset = float(op.result["offset_n"])
        if self.state in self._OP_STATES.values():
            self.state = RigState.IDLE
        data = dict(op.result)
        data["op"] = op.name
        data["x_p_m"] = data.get("x_p_m", self._hold_x)
        data["force_offset_n"] = self._force_offset
        self.events.append(LoopEvent(EventKind.OP_ENDED, None, self.ring.head, now, status=status or op.status,
                                     reason=reason or op.reason, data=data))

    def _hold_run(self, run_id: int, now: int) -> None:
        active = self._active
        if active is None or self.active_run_id != run_id or active.held:
            return
        t = active.hold()
        self.events.append(LoopEvent(EventKind.HELD, run_id, self.ring.head, now,
                                     data={"seq": active.k, "program_t_s": t, "f_cmd_n": active.held_command}))

    def _resume_run(self, run_id: int, now: int) -> None:
        active = self._active
        if active is None or self.active_run_id != run_id or not active.held:
            return
        active.resume()
        self.events.append(LoopEvent(EventKind.RESUMED, run_id, self.ring.head, now,
                                     data={"seq": active.k, "held_ticks": active.held_ticks}))

    @property
    def force_offset_n(self) -> float:
        """The tare in use [N]."""
        return self._force_offset

    def _rearm(self, now: int) -> None:
        """Leave ESTOPPED or FAULT; after a rig fault, resynchronise the rig and read it once, or stay in FAULT and say why."""
        rig = self.rig
        try:
            if self._unopened:
                rig.open()
                self._unopened = False
            elif self._rig_broken and isinstance(rig, Recovering):
                rig.recover()  # a driver's own resynchronisation (flush, identify) after a fault
            rig.rearm()
            if self._rig_broken:
                f, x = rig.read()  # this tick's one read and command: the rig must answer and take a command again
                rig.command(x)
                self._hold_x = x
                self._last_reading = (f - self._force_offset, x)
                self._io_done = True
        except Exception as exc:  # noqa: BLE001 — a rig that cannot come back keeps the console in FAULT
            reason = f"re-arm failed: {type(exc).__name__}: {exc}"
            self.last_fault = reason
            self.events.append(LoopEvent(EventKind.REARM_FAILED, None, self.ring.head, now, reason=reason))
            return
        self._rig_broken = False
        self.last_fault = None
        self.state = RigState.IDLE
        # The limits a rig opened or reopened with (a DAQ rig's depend on its AO range): the console's copy follows them.
        self.events.append(LoopEvent(EventKind.REARMED, None, self.ring.head, now, data={"limits": rig.limits.model_dump()}))

    def _rig_fault(self, exc: Exception, tick: int, now: int) -> None:
        """An exception from the rig (or from the test's code) inside a tick: stop the rig, FAULT, end the run failed."""
        active = self._active
        where = f" in tick {active.k} of run {self.active_run_id}" if active is not None else f" at loop tick {tick}"
        reason = f"rig fault{where}: {type(exc).__name__}: {exc}"
        self._rig_broken = True
        self.last_fault = reason
        try:
            self.rig.stop()
        except Exception:  # noqa: BLE001 — stopping is best effort on a rig that just failed
            pass
        if self._op is not None:
            self._op_end(self._op, now, "fault", reason)
        if active is not None:
            self.state = RigState.FAULT
            self._end_run("failed", reason, now, outcome="fault", data={"seq": active.k, "error": type(exc).__name__})
        self.state = RigState.FAULT
        self.events.append(LoopEvent(EventKind.FAULT, None, self.ring.head, now, reason=reason))

    def _start_run(self, cmd: StartRun, now: int) -> None:
        if self.state is not RigState.IDLE or self._active is not None:
            self.events.append(LoopEvent(EventKind.REJECTED, cmd.run_id, self.ring.head, now, reason=f"rig is {self.state.value}"))
            return
        loop = cmd.plan.build(self.rig, self.ring)
        loop.start(self._last_reading, self._force_offset)
        rig = self.rig
        self._clock_at_start = rig.clock_counts() if isinstance(rig, ClockPaced) and rig.paced_by_hardware else None
        gc.freeze()
        gc.disable()
        self._start = cmd
        self._active = loop
        self.status.fields.active_k = 0
        self.active_run_id = cmd.run_id
        self.state = RigState.RUNNING
        first_deadline = self.epoch_ns + self.status.fields.ticks * self.period_ns  # this tick's
        self.events.append(LoopEvent(EventKind.STARTED, cmd.run_id, self.ring.head, now,
                                     data={"x_p0_m": loop.x_p0, "f0_n": loop.f0, "first_deadline_monotonic_ns": first_deadline,
                                           "approach_ticks": loop.approach_ticks, "force_offset_n": self._force_offset}))

    def _stop_on_code(self, code: int, now: int) -> None:
        active = self._active
        assert active is not None and self._start is not None
        seq = active.k - 1
        data = {"code": code, "seq": seq, "t_s": seq * active.period_s}
        row = self.ring.rows(self.ring.head - 1, self.ring.head)
        if row.shape[0]:
            last = row[0]
            data.update({"force_n": float(last[COL["f_n"]]), "strain": float(last[COL["strain"]]), "x_p_m": float(last[COL["x_p_m"]])})
        if code == RUPTURE:
            self._end_run("completed", REASONS[code], now, outcome="ruptured", data=data)
            return
        if code == UNTRUSTED:
            reason = active.controller.refused or REASONS[code]
            self._end_run("aborted", reason, now, outcome="identification", data=data)
            return
        on_limit = self._start.on_limit
        retract_to = active.x_p0
        step = self._start.retract_m_per_s * self.period_s
        self._end_run("aborted", REASONS[code], now, outcome="limit", data=data)
        if on_limit == "retract" and self.state is RigState.IDLE:
            self._retract_target = retract_to
            self._retract_step = step
            self.state = RigState.RETRACTING

    def _end_run(self, status: str, reason: str | None, now: int, hold: bool = False,
                 outcome: str | None = None, data: dict[str, Any] | None = None) -> None:
        run_id = self.active_run_id
        active = self._active
        self._active = None
        self._start = None
        self.active_run_id = None
        if active is not None:
            # Hold where the test left the piezo: where it was last read, or its last command.
            self._last_reading = (active.last_f, active.last_x)
            self._hold_x = active.last_x if hold else active.last_command
        if self.state is RigState.RUNNING:
            self.state = RigState.IDLE
        gc.unfreeze()
        gc.enable()
        payload = dict(data or {})
        counts0, self._clock_at_start = self._clock_at_start, None
        rig = self.rig
        if counts0 is not None and isinstance(rig, ClockPaced):
            # what the device itself counted during the run: late reads, sample clocks missed, late writes
            payload["clock"] = {k: v - counts0.get(k, 0) for k, v in rig.clock_counts().items()}
        report = active.controller.report() if active is not None else None
        if report is not None:
            payload["controller"] = report  # once, at the run's end: the nominal in use and the identification
        if outcome:
            payload["outcome"] = outcome
        self.events.append(LoopEvent(EventKind.ENDED, run_id, self.ring.head, now, status=status, reason=reason, data=payload))

    def _estop(self, cmd: EStop, now: int) -> None:
        self.rig.stop()
        if self._op is not None:
            self._op_end(self._op, now, "estop", cmd.reason)
        latency = self._estop_latency(cmd, now)
        if self._active is not None:
            self.state = RigState.ESTOPPED
            self._end_run("aborted", cmd.reason, now, hold=True, outcome="estop", data=latency)
        self.state = RigState.ESTOPPED
        self.events.append(LoopEvent(EventKind.ESTOP, None, self.ring.head, now, reason=cmd.reason, data=latency))

    def _estop_latency(self, cmd: EStop, now: int) -> dict[str, float]:
        """`latency_ticks`: the loop's ticks from the command reaching its queue to the hold, the holding tick
        included (at most 2: commands are taken at every tick). `latency_ms`: wall time from the console's request,
        through any process boundary and scheduling delay of this machine."""
        out: dict[str, float] = {}
        if cmd.queued_tick >= 0:
            out["latency_ticks"] = float(self.status.ticks - cmd.queued_tick + 1)
        if cmd.submitted_ns:
            out["latency_ms"] = (now - cmd.submitted_ns) * 1e-6
        return out

    def _fault(self, now: int) -> None:
        reason = self._fault_reason or "fault"
        self._fault_reason = None
        self.last_fault = reason
        self.rig.stop()
        if self._op is not None:
            self._op_end(self._op, now, "fault", reason)
        if self._active is not None:
            self.state = RigState.FAULT
            self._end_run("failed", reason, now, hold=True, outcome="fault")
        self.state = RigState.FAULT
        self.events.append(LoopEvent(EventKind.FAULT, None, self.ring.head, now, reason=reason))


def configure_interpreter() -> None:
    """Process-wide timing measures (docs/realtime-loop.md): a 100 µs GIL switch interval."""
    sys.setswitchinterval(1e-4)
