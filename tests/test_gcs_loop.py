"""The console's loop thread on the GCS backend against a faulty simulated controller: a link fault leaves the loop in FAULT with the rig stopped; re-arm returns to idle, or stays in FAULT saying why."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest
from gcs_simulator import GcsSimulator
from gcs_simulator import calibration as gcs_calibration

from app.loop import Rearm, Ring
from app.loop.thread import LoopThread
from hardware.gcs import GcsRig, GcsSettings

CAL = gcs_calibration("gcs loop rig")
TIMEOUT_S = 0.6


def _until(cond: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.01)
    raise AssertionError("condition not met in time")


@pytest.fixture
def looped() -> Iterator[tuple[LoopThread, GcsRig, GcsSimulator]]:
    sim = GcsSimulator(tmx_um=90.0, position_um=20.0, analog_input=lambda x_um: 0.05 + 0.1 * max(x_um - 10.0, 0.0))
    sim.start()
    rig = GcsRig(GcsSettings(host="127.0.0.1", port=sim.port, check_link_on_open=False, timeout_s=TIMEOUT_S,
                             period_s=5e-3, error_check_every=10), CAL)
    rig.open()
    loop = LoopThread(rig, Ring(10_000), 5e-3, realtime_priority=False, spin_ns=0)  # 200 Hz holds: light on a shared machine
    loop.start()
    try:
        assert loop.wait_ready()
        yield loop, rig, sim
    finally:
        loop.shutdown()
        rig.close()
        sim.stop()


def test_a_late_answer_faults_the_loop_and_rearm_returns_it_to_idle(looped: tuple[LoopThread, GcsRig, GcsSimulator]) -> None:
    loop, rig, sim = looped
    _until(lambda: len(sim.moves_um) > 5)  # the loop holds the piezo: MOV every tick
    sim.inject("late", command="POS?", delay_s=2 * TIMEOUT_S)
    _until(lambda: loop.state.value == "fault")
    assert loop.is_alive() and rig.held
    assert loop.last_fault is not None and "RigError: lost the GCS controller" in loop.last_fault
    moves = len(sim.moves_um)
    time.sleep(0.1)
    assert len(sim.moves_um) == moves  # in FAULT the loop sends the controller nothing
    loop.submit(Rearm())
    _until(lambda: loop.state.value == "idle")
    assert rig.recoveries == 1 and not rig.held and loop.last_fault is None
    assert any(e.kind == "rearmed" for e in tuple(loop.events))
    _until(lambda: len(sim.moves_um) > moves + 5)  # holding again
    assert sim.moves_um[-1] == pytest.approx(20.0)


def test_rearm_while_the_controller_is_gone_stays_in_fault_and_says_why(looped: tuple[LoopThread, GcsRig, GcsSimulator]) -> None:
    loop, rig, sim = looped
    port = sim.port
    sim.stop()
    _until(lambda: loop.state.value == "fault")
    loop.submit(Rearm())
    _until(lambda: any(e.kind == "rearm_failed" for e in tuple(loop.events)))
    assert loop.state.value == "fault" and loop.is_alive() and rig.held
    assert loop.last_fault is not None and "re-arm failed: RigError: cannot recover the GCS controller" in loop.last_fault
    back = GcsSimulator(tmx_um=90.0, position_um=20.0)
    back.start(port)  # the controller is back at its address
    try:
        loop.submit(Rearm())
        _until(lambda: loop.state.value == "idle")
        assert rig.reconnects == 1
        _until(lambda: len(back.moves_um) > 5)
    finally:
        loop.shutdown()
        back.stop()
