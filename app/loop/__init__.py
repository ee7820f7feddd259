"""The control loop: the tick, its ring and columns, and the two forms that run it behind one `Loop`.

    columns     the tick row's columns (SI) and their display names, defined once
    ring        the single-writer ring of tick rows (own or shared memory)
    tick        `ClosedLoop.tick`: one test, tick by tick (also run offline by `fibril simulate`)
    ops         the rig's operations between runs (jog, return, unload, tare, find slack), stepped by the loop
    messages    commands in, events out, the wire messages of the loop's process (typed dataclasses)
    status      the status block the loop rewrites every tick (a named ctypes layout)
    thread      `LoopThread`: the real-time thread, at absolute deadlines
    process     `LoopProcess`: the same thread in a process of its own, ring and status shared
    interface   `Loop` and `RigInfo`: what the rest of the console uses of either form
    watchdog    trips the loop when its heartbeat stops during a run
    priority    real-time scheduling for the console's and the loop's threads
"""

from .columns import COL, COLUMNS, DISPLAY_COLUMNS, NCOL, column_table
from .interface import Loop, RigInfo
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
    StartRun,
    Tare,
    Unload,
)
from .ring import Ring, SharedRing
from .status import LoopStatus, RigState
from .tick import ClosedLoop, LoopPlan, StrainReference, approach_ticks_for, run_offline

__all__ = [
    "COL", "COLUMNS", "DISPLAY_COLUMNS", "NCOL", "AbortRun", "ClosedLoop", "Command", "EStop", "EventKind", "Fault",
    "Loop", "LoopEvent", "LoopPlan", "LoopStatus", "Rearm", "Retract", "RigInfo", "RigState", "Ring", "SharedRing",
    "StartRun", "StrainReference", "column_table", "run_offline", "Move", "Unload", "Tare", "FindSlack", "HoldRun",
    "ResumeRun", "approach_ticks_for",
]
