"""A rig fault never kills the control loop: FAULT with the reason, the rig stopped, the run failed with every tick kept.

The rig is the twin with faults injected where a device fails (a read, a command; a driver's
RigError or a library's bare ValueError); it recovers on re-arm only once its fault is cleared,
as a real link comes back.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from fibril_runs import add_sample as _sample

from app.api.rig import health
from app.console import Console
from app.loop import COL
from app.protocols import StepProtocol
from app.runs.manager import read_rows
from app.runs.state import RunStatus
from app.settings import Settings
from app.storage.models import Run
from controller import ControllerKind, ControllerSettings
from hardware import RigError, RigLimits
from hardware.sim import SimulatedRig, TwinParams


class FaultyRig(SimulatedRig):
    """The twin, failing from the n-th read or command on (counted from arming) until `heal()`."""

    def __init__(self, params: TwinParams) -> None:
        super().__init__(params)
        self.fail_read_after: int | None = None
        self.fail_command_after: int | None = None
        self.error: type[Exception] = RigError
        self.reads = 0
        self.commands = 0
        self.stops = 0
        self.recovered = 0

    def arm(self, *, read_after: int | None = None, command_after: int | None = None, error: type[Exception] = RigError) -> None:
        self.reads = self.commands = 0
        self.fail_read_after, self.fail_command_after, self.error = read_after, command_after, error

    def heal(self) -> None:
        self.fail_read_after = self.fail_command_after = None

    def read(self) -> tuple[float, float]:
        self.reads += 1
        if self.fail_read_after is not None and self.reads > self.fail_read_after:
            raise self.error("link lost: no answer to the position query")
        return super().read()

    def command(self, x_p_m: float) -> None:
        self.commands += 1
        if self.fail_command_after is not None and self.commands > self.fail_command_after:
            raise self.error("controller error 10: value out of limits")
        super().command(x_p_m)

    def stop(self) -> None:
        self.stops += 1
        super().stop()

    def recover(self) -> None:
        self.recovered += 1


@pytest.fixture
def rig_console(tmp_path: Path):  # type: ignore[no-untyped-def]
    rig = FaultyRig(TwinParams(fibril_model="paper"))
    c = Console(Settings(data_dir=tmp_path, viser_enabled=False, loop_process=False, watchdog_s=0.25), rig=rig)
    c.start()
    try:
        yield c, rig
    finally:
        rig.heal()
        c.stop()



def _until(cond, timeout: float = 10.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError("condition not met in time")


def _run(c: Console, run_id: int) -> Run:
    assert c.sessions is not None
    with c.sessions() as s:
        run = s.get(Run, run_id)
        assert run is not None
        return run


def _ticking(c: Console) -> bool:
    """The loop still ticks: its tick counter moves."""
    assert c.loop is not None
    t0 = c.loop.ticks
    time.sleep(0.05)
    return c.loop.ticks > t0 + 10


@pytest.mark.parametrize("where", ["read", "command"])
@pytest.mark.parametrize("error", [RigError, ValueError])
def test_a_fault_during_a_run_fails_it_keeps_every_tick_and_the_loop_ticks_on(rig_console, where: str, error: type) -> None:  # type: ignore[no-untyped-def]
    c, rig = rig_console
    assert c.manager is not None and c.sessions is not None
    sid = _sample(c)
    run_id = c.manager.start(sid, StepProtocol(step_at_s=0.3, duration_s=3.0), None,
                             ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
    _until(lambda: _run(c, run_id).status == RunStatus.RUNNING.value)
    time.sleep(0.2)
    rig.arm(**{f"{where}_after": 50}, error=error)  # type: ignore[arg-type]
    _until(lambda: RunStatus(_run(c, run_id).status).finished)
    run = _run(c, run_id)
    assert run.status == "failed" and run.outcome == "fault"
    assert run.failure_reason is not None and error.__name__ in run.failure_reason and "rig fault" in run.failure_reason
    rows = read_rows(c.sessions, run_id)
    assert rows.shape[0] == run.stored_ticks > 0
    np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(rows.shape[0]))
    assert rig.held and rig.stops >= 1  # the rig was stopped
    assert c.loop is not None and c.loop.is_alive() and _ticking(c)
    assert c.loop.state.value == "fault"
    h = health(c)
    assert h["status"] == "fault" and h["loop_alive"] and error.__name__ in (h["reason"] or "")

    # Re-arm while the link is still down: refused, still FAULT, and health says why.
    c.manager.rearm()
    _until(lambda: "re-arm failed" in (c.manager.last_fault or ""))  # type: ignore[union-attr]
    assert c.loop.state.value == "fault" and c.loop.is_alive()
    # The link comes back: re-arm resynchronises the rig and the next run completes.
    rig.heal()
    c.manager.rearm()
    _until(lambda: c.loop.state.value == "idle")  # type: ignore[union-attr]
    assert rig.recovered >= 2 and health(c)["status"] == "ok"
    again = c.manager.start(sid, StepProtocol(step_at_s=0.2, duration_s=0.5), None,
                            ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
    _until(lambda: RunStatus(_run(c, again).status).finished)
    assert _run(c, again).status == "completed"


def test_a_fault_while_idle_puts_the_rig_in_fault_and_the_loop_stays_alive(rig_console) -> None:  # type: ignore[no-untyped-def]
    c, rig = rig_console
    assert c.loop is not None and c.manager is not None
    rig.arm(read_after=5)
    _until(lambda: c.loop.state.value == "fault")  # type: ignore[union-attr]
    assert c.loop.is_alive() and _ticking(c)
    assert "at loop tick" in (c.manager.last_fault or "") or "at loop tick" in (c.loop.last_fault or "")  # type: ignore[union-attr]
    reads = rig.reads
    time.sleep(0.1)
    assert rig.reads == reads  # in FAULT the loop leaves the broken rig alone
    with pytest.raises(Exception, match="re-arm|fault"):
        c.manager.start(_sample(c), StepProtocol(step_at_s=0.2, duration_s=0.5), None, ControllerSettings())
    rig.heal()
    c.manager.rearm()
    _until(lambda: c.loop.state.value == "idle")  # type: ignore[union-attr]
    assert rig.reads > reads


class LinkDownRig(SimulatedRig):
    """The twin whose link is down while the file `down_flag` exists (a rig in the loop's own process,
    where a test cannot reach it): every read raises a RigError, and `recover()` says the controller
    does not answer, as a real one does, until the file is removed."""

    def __init__(self, params: TwinParams, down_flag: Path) -> None:
        super().__init__(params)
        self.down_flag = down_flag

    def read(self) -> tuple[float, float]:
        if self.down_flag.exists():
            raise RigError("link lost: no answer to the position query")
        return super().read()

    def recover(self) -> None:
        if self.down_flag.exists():
            raise RigError("the controller does not answer *IDN?")


def test_in_the_loops_own_process_a_rig_fault_fails_the_run_and_re_arm_recovers_once_the_link_is_back(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).resolve().parent))  # the child unpickles this module's rig
    flag = tmp_path / "link-down"
    rig = LinkDownRig(TwinParams(fibril_model="paper"), flag)
    c = Console(Settings(data_dir=tmp_path, viser_enabled=False, loop_process=True, watchdog_s=0.25), rig=rig)
    c.start()
    try:
        assert c.manager is not None and c.sessions is not None and c.loop is not None
        sid = _sample(c)
        run_id = c.manager.start(sid, StepProtocol(step_at_s=0.3, duration_s=5.0), None,
                                 ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
        _until(lambda: c.loop.active_k > 500)  # type: ignore[union-attr]
        flag.touch()
        _until(lambda: RunStatus(_run(c, run_id).status).finished)
        run = _run(c, run_id)
        assert run.status == "failed" and run.outcome == "fault"
        assert "RigError" in (run.failure_reason or "") and "link lost" in (run.failure_reason or "")
        rows = read_rows(c.sessions, run_id)
        assert 500 < rows.shape[0] == run.stored_ticks < run.expected_ticks, "every tick the loop made is stored"
        np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(rows.shape[0]))
        assert c.loop.is_alive() and _ticking(c), "the loop's process ticks on"
        h = health(c)
        assert h["status"] == "fault" and h["loop_alive"] and "link lost" in (h["reason"] or "")

        c.manager.rearm()  # the link is still down: refused, and health says why
        _until(lambda: "re-arm failed" in (c.manager.last_fault or ""))  # type: ignore[union-attr]
        assert c.loop.state.value == "fault" and "*IDN?" in (health(c)["reason"] or "")
        flag.unlink()
        c.manager.rearm()
        _until(lambda: c.loop.state.value == "idle")  # type: ignore[union-attr]
        assert health(c)["status"] == "ok"
        again = c.manager.start(sid, StepProtocol(step_at_s=0.2, duration_s=0.5), None,
                                ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
        _until(lambda: RunStatus(_run(c, again).status).finished)
        assert _run(c, again).status == "completed"
    finally:
        c.stop()


class OffAtStartRig(LinkDownRig):
    """A rig switched off when the console starts: `open()` raises while the flag file exists."""

    def open(self) -> None:
        if self.down_flag.exists():
            raise RigError("cannot reach the controller at tcp 192.0.2.7:50000: connection refused")
        super().open()
        self.limits = RigLimits(x_min_m=1e-6, x_max_m=80e-6)  # opening narrows them, as a DAQ rig's AO range does


def test_a_stop_that_fails_faults_the_loop_and_a_later_rearm_recovers(rig_console) -> None:  # type: ignore[no-untyped-def]
    """An e-stop whose `stop()` raises: the run ends failed with every tick, the loop is in FAULT and leaves the rig
    alone, health names the error; once the rig answers again a re-arm brings it back."""
    c, rig = rig_console
    assert c.manager is not None and c.sessions is not None and c.loop is not None
    sid = _sample(c)
    run_id = c.manager.start(sid, StepProtocol(step_at_s=0.2, duration_s=5.0), None,
                             ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
    _until(lambda: c.loop.active_k > 300)  # type: ignore[union-attr]

    def broken_stop() -> None:
        rig.stops += 1
        raise RigError("controller error 10: HLT refused")

    rig.stop = broken_stop  # type: ignore[method-assign]
    c.manager.estop("operator")
    _until(lambda: RunStatus(_run(c, run_id).status).finished)
    run = _run(c, run_id)
    assert run.status == "failed" and "HLT refused" in (run.failure_reason or "")
    rows = read_rows(c.sessions, run_id)
    assert rows.shape[0] == run.stored_ticks > 300
    np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(rows.shape[0]))
    assert c.loop.state.value == "fault" and c.loop.is_alive() and _ticking(c)
    reads = rig.reads
    time.sleep(0.1)
    assert rig.reads == reads  # a rig that failed to stop is left alone
    assert "HLT refused" in (health(c)["reason"] or "")
    del rig.stop  # the controller answers again
    c.manager.rearm()
    _until(lambda: c.loop.state.value == "idle")  # type: ignore[union-attr]
    assert health(c)["status"] == "ok" and rig.reads > reads


@pytest.mark.parametrize("loop_process", [False, True], ids=["thread", "process"])
def test_a_rig_off_at_start_leaves_the_console_up_in_fault_and_rearm_opens_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, loop_process: bool) -> None:
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).resolve().parent))  # the child unpickles this module's rig
    flag = tmp_path / "rig-off"
    flag.touch()
    rig = OffAtStartRig(TwinParams(fibril_model="paper"), flag)
    c = Console(Settings(data_dir=tmp_path, viser_enabled=False, loop_process=loop_process, watchdog_s=0.25), rig=rig)
    c.start()  # does not raise: the console comes up and says what is wrong
    try:
        assert c.manager is not None and c.loop is not None
        assert c.loop.state.value == "fault" and c.loop.is_alive()
        _until(lambda: "did not open" in (health(c)["reason"] or ""))
        h = health(c)
        assert h["status"] == "fault" and h["loop_alive"] and "connection refused" in (h["reason"] or "")
        sid = _sample(c)
        with pytest.raises(Exception, match="re-arm|fault"):
            c.manager.start(sid, StepProtocol(step_at_s=0.2, duration_s=0.5), None, ControllerSettings())
        c.manager.rearm()  # still off: refused, saying why
        _until(lambda: "re-arm failed" in (c.manager.last_fault or ""))  # type: ignore[union-attr]
        assert c.loop.state.value == "fault" and "connection refused" in (c.manager.last_fault or "")
        flag.unlink()  # switched on
        c.manager.rearm()
        _until(lambda: c.loop.state.value == "idle")  # type: ignore[union-attr]
        assert health(c)["status"] == "ok"
        _until(lambda: c.rig.limits.x_max_m == 80e-6)  # the console's copy follows, in either loop form
        run_id = c.manager.start(sid, StepProtocol(step_at_s=0.2, duration_s=0.5), None,
                                 ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
        _until(lambda: RunStatus(_run(c, run_id).status).finished)
        assert _run(c, run_id).status == "completed"
    finally:
        c.stop()
