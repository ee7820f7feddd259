"""What passes between the console and its control loop: commands in, events out, and the wire
messages of the loop's own process.

Every message is a frozen dataclass; the process boundary pickles them as they are, so both
sides share this one schema and dispatch on the type, never on a tuple's position.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Any

from hardware import RigLimits

if TYPE_CHECKING:
    from hardware import Rig

    from .tick import LoopPlan


# -- commands: console → loop -------------------------------------------------------------------
@dataclass(frozen=True)
class StartRun:
    """Start a prepared test (its parts built off the loop thread; the loop wires them to its rig and ring).

    After a limit the rig holds (`on_limit="hold"`) or moves back to the test's start position
    at `retract_m_per_s` (`"retract"`): the fibril is then at the force it started with, or
    slack if it lengthened plastically. (Stopping at the first zero-force reading instead would
    leave a viscoelastic fibril to pull the force back up as it relaxes.)
    """

    run_id: int
    plan: LoopPlan
    on_limit: str = "hold"
    retract_m_per_s: float = 2e-6


@dataclass(frozen=True)
class AbortRun:
    """End the active run as aborted."""

    run_id: int
    reason: str


@dataclass(frozen=True)
class EStop:
    """Hold the piezo where it is, end any run; stay stopped until re-armed."""

    reason: str = "e-stop"
    submitted_ns: int = 0
    """When the console asked (CLOCK_MONOTONIC); 0 if unknown."""
    queued_tick: int = -1
    """The loop's tick count when the command reached its queue (stamped by `LoopThread.submit`)."""


@dataclass(frozen=True)
class Rearm:
    """Leave the e-stopped or fault state (after a rig fault, resynchronise the rig first)."""


@dataclass(frozen=True)
class Fault:
    """End any run as failed and stay in FAULT (from a watchdog outside the loop's process)."""

    reason: str


@dataclass(frozen=True)
class Retract:
    """While idle, move the piezo to `target_m` at `rate_m_per_s` (unloading between queued runs)."""

    target_m: float
    rate_m_per_s: float


@dataclass(frozen=True)
class Move:
    """While idle, move the piezo to `target_m` (clamped to the travel) at `rate_m_per_s`; `op` ("jog", "return")
    names it in its `OP_ENDED` event. It stops where it is if |force| passes `force_max_n`."""

    op: str
    target_m: float
    rate_m_per_s: float
    force_max_n: float


@dataclass(frozen=True)
class Unload:
    """While idle, bring the force to `target_n` under integral force control: the setpoint ramps from the present
    force at `rate_n_per_s`; the piezo moves `gain_m_per_n`·error a tick, at most `speed_m_per_s`. Done when the mean
    of `settle_ticks` readings is within `tolerance_n`; the piezo then holds. Gives up after `timeout_ticks`."""

    target_n: float
    rate_n_per_s: float
    gain_m_per_n: float
    speed_m_per_s: float
    tolerance_n: float
    settle_ticks: int
    timeout_ticks: int
    force_max_n: float


@dataclass(frozen=True)
class Tare:
    """While idle, average `n_ticks` readings with the piezo held; if at rest (std ≤ `max_std_n`, the halves' means
    within `max_drift_n`, |mean| ≤ `max_offset_n`) the mean becomes the zero of every later reading."""

    n_ticks: int
    max_std_n: float
    max_drift_n: float
    max_offset_n: float


@dataclass(frozen=True)
class FindSlack:
    """While idle, back off `backoff_m`, measure the baseline over `baseline_ticks`, approach at `speed_m_per_s`
    until the mean of `window_ticks` readings passes baseline + max(k_sigma·σ/√window, min_threshold_n), then back
    off `backoff_m` again. At most `max_travel_m` of approach beyond the start."""

    sample_id: int
    backoff_m: float
    speed_m_per_s: float
    baseline_ticks: int
    window_ticks: int
    k_sigma: float
    min_threshold_n: float
    max_travel_m: float


@dataclass(frozen=True)
class HoldRun:
    """Hold the running test's present force command: its programme's clock stops (recorded as a `HELD` event)."""

    run_id: int


@dataclass(frozen=True)
class ResumeRun:
    """Let a held test's programme clock go on from where it stopped."""

    run_id: int


RigOperation = Move | Unload | Tare | FindSlack

Command = StartRun | AbortRun | EStop | Rearm | Retract | Fault | Move | Unload | Tare | FindSlack | HoldRun | ResumeRun


class EventKind(str, Enum):
    """What a `LoopEvent` reports."""

    STARTED = "started"  # a run's first tick (data: first_deadline_monotonic_ns, ...)
    REJECTED = "rejected"  # a StartRun the loop could not take (another run active, rig not idle)
    ENDED = "ended"  # a run's last tick (status, reason, data: outcome, controller report)
    ESTOP = "estop"  # the rig holds; data: latency_ticks, latency_ms
    FAULT = "fault"  # the rig is stopped and in FAULT (reason)
    REARMED = "rearmed"  # back to idle
    REARM_FAILED = "rearm_failed"  # still in FAULT (reason)
    OP_ENDED = "op_ended"  # a rig operation ended (status done/refused/limit/failed/estop, data: op and its figures)
    HELD = "held"  # a run's programme clock stopped (data: seq, programme time)
    RESUMED = "resumed"  # it goes on (data: seq, held ticks)


# -- events: loop → console ----------------------------------------------------------------------
@dataclass(frozen=True)
class LoopEvent:
    """Something the loop reports: a run started or ended (with the ring position), an e-stop."""

    kind: EventKind
    run_id: int | None
    ring_head: int
    tick_ns: int
    status: str | None = None
    reason: str | None = None
    data: dict[str, Any] = field(default_factory=dict)


# -- the loop's process: its wire messages besides commands and events ---------------------------
@dataclass(frozen=True)
class ChildStart:
    """Console → child, first message: build the loop around `rig` (not yet opened)."""

    capacity: int
    rig: Rig
    period_s: float
    realtime_priority: bool
    loop_priority: int
    spin_ns: int | None
    helper_priority: int
    cpu: int | None
    time_scale: float = 1.0
    """> 1: the loop paces itself on a virtual clock this many times faster (`clock.ScaledClock`; the twin only)"""
    clock_origin_ns: int = 0
    """the virtual clock's origin on CLOCK_MONOTONIC, shared with the console's watchdog"""


@dataclass(frozen=True)
class ChildReady:
    """Child → console: the rig is open and the loop ticks."""

    priority: dict[str, Any]
    helper_priority: dict[str, Any]
    epoch_ns: int
    backend: str
    period_s: float
    limits: RigLimits
    virtual_time: bool


@dataclass(frozen=True)
class ChildFailed:
    """Child → console: the rig did not open or the loop did not start; the child exits."""

    reason: str


@dataclass(frozen=True)
class RigCall:
    """Console → child: run one of the rig's console calls (`describe`, `mount`) on the real rig."""

    call_id: int
    method: str
    args: tuple[Any, ...] = ()


@dataclass(frozen=True)
class RigReply:
    """Child → console: the call's value (ok) or the exception it raised."""

    call_id: int
    ok: bool
    value: Any


@dataclass(frozen=True)
class Quit:
    """Console → child: stop the loop, hold and close the rig, exit."""


@dataclass(frozen=True)
class Closed:
    """Child → console: the rig is closed; the last message."""


ToChild = (ChildStart | RigCall | Quit | StartRun | AbortRun | EStop | Rearm | Retract | Fault | Move | Unload | Tare
           | FindSlack | HoldRun | ResumeRun)
FromChild = ChildReady | ChildFailed | RigReply | LoopEvent | Closed
