"""The loop's published deadlines: a run's tick `seq` was due at first_deadline_monotonic_ns + seq·period."""

from __future__ import annotations

import time

import numpy as np

from app.loop.tick import LoopPlan, StrainReference
from app.loop import StartRun
from app.loop.thread import LoopThread
from app.loop import COL, Ring
from controller import ControllerSettings, Hold, Program, build_controller
from hardware.sim import SimulatedRig


def test_a_runs_first_deadline_is_its_tick_0s() -> None:
    """Each tick's stored lateness is its start minus first_deadline_monotonic_ns + seq·T: the same deadlines, not off by one."""
    rig = SimulatedRig()
    rig.open()
    ring = Ring(10_000)
    loop = LoopThread(rig, ring, rig.period_s, realtime_priority=False)
    loop.start()
    try:
        assert loop.wait_ready()
        time.sleep(0.05)
        ctrl = build_controller(ControllerSettings(), rig.period_s, rig.limits.x_min_m, rig.limits.x_max_m)
        loop.submit(StartRun(1, LoopPlan(ctrl, Program([Hold(0.0, 0.1)]), StrainReference(50e-6, 5.0))))
        deadline = time.monotonic() + 5
        # tuple(loop.events) copies the deque in one step; iterating it directly races the loop thread's appends
        while not any(e.kind == "ended" for e in tuple(loop.events)) and time.monotonic() < deadline:
            time.sleep(0.01)
        started = next(e for e in tuple(loop.events) if e.kind == "started")
    finally:
        loop.shutdown()
        rig.close()
    period_ns = round(rig.period_s * 1e9)
    first = started.data["first_deadline_monotonic_ns"]
    assert (first - loop.epoch_ns) % period_ns == 0 and first > loop.epoch_ns
    rows = ring.rows(started.ring_head, started.ring_head + 50)
    np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(50))
    # Tick 0 began when the loop took the command (the event's time): its lateness is measured from first_deadline_monotonic_ns.
    assert abs((started.tick_ns - first) * 1e-9 - rows[0, COL["late_s"]]) < 1e-9
    # One period off either way would put every tick a full period late (or early). A loaded machine may
    # stall tick 0 itself, so the test asks that some tick of the run met its deadline within a period.
    late = rows[:, COL["late_s"]]
    assert np.all(late >= 0) and float(np.min(late)) < rig.period_s
