"""Limits, faults, e-stop and watchdog on a running console (real loop thread, real SQLite file)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fibril_runs import add_sample as _sample

from app.console import Console
from app.loop import COL
from app.protocols import StepProtocol
from app.runs.manager import read_rows
from app.runs.state import RunStatus
from app.settings import Settings
from app.storage.models import Run, RunEvent, Sample
from controller import ControllerKind, ControllerSettings, PIGains
from hardware import RigLimits
from hardware.sim import SimulatedRig, TwinParams


class FaultyTwin(SimulatedRig):
    """The twin with a sensor failure from tick `at` on: NaN force, or a frozen reading."""

    def __init__(self, params: TwinParams, at: int, mode: str) -> None:
        super().__init__(params)
        self.at = at
        self.mode = mode
        self.reads = 0
        self._frozen: tuple[float, float] | None = None

    def read(self) -> tuple[float, float]:
        self.reads += 1
        value = super().read()
        if self.reads < self.at:
            return value
        if self.mode == "nan":
            return math.nan, value[1]
        self._frozen = self._frozen or value
        return self._frozen


class StallingTwin(SimulatedRig):
    """The twin whose link hangs once for `stall_s` (like a stuck driver call), `stall_after` reads after arming.

    `arm_on_move_m`: arm itself at the first command that moves the piezo more than this from the
    one before (a run's step), for a rig that lives where a test cannot reach it.
    """

    def __init__(self, params: TwinParams, stall_after: int, stall_s: float, arm_on_move_m: float | None = None) -> None:
        super().__init__(params)
        self.stall_after = stall_after
        self.stall_s = stall_s
        self.arm_on_move_m = arm_on_move_m
        self.armed = False
        self.count = 0
        self._last_cmd: float | None = None

    def command(self, x_p_m: float) -> None:
        last, self._last_cmd = self._last_cmd, x_p_m
        if self.arm_on_move_m is not None and last is not None and abs(x_p_m - last) > self.arm_on_move_m:
            self.armed = True
        super().command(x_p_m)

    def read(self) -> tuple[float, float]:
        if self.armed:
            self.count += 1
            if self.count == self.stall_after:
                time.sleep(self.stall_s)
        return super().read()


def _console(tmp_path: Path, rig: SimulatedRig | None = None, **settings: object) -> Console:
    settings.setdefault("watchdog_s", 0.25)  # only the watchdog test runs at a tight deadline
    settings.setdefault("loop_process", False)  # these tests watch the rig object itself: the loop stays a thread here
    # These tests drive the paper's controllers into limits on purpose: admission refuses only an instability.
    settings.setdefault("admission_overshoot_pct", None)
    s = Settings(data_dir=tmp_path, viser_enabled=False, **settings)  # type: ignore[arg-type]
    c = Console(s, rig=rig)
    c.start()
    return c


@pytest.fixture
def make_console(tmp_path: Path) -> Iterator[object]:
    made: list[Console] = []

    def make(rig: SimulatedRig | None = None, **settings: object) -> Console:
        c = _console(tmp_path / f"c{len(made)}", rig, **settings)
        made.append(c)
        return c

    yield make
    for c in made:
        c.stop()



def _wait_end(c: Console, run_id: int, timeout: float = 20.0) -> Run:
    assert c.manager is not None and c.sessions is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with c.sessions() as s:
            run = s.get(Run, run_id)
            assert run is not None
            if RunStatus(run.status).finished:
                return run
        time.sleep(0.02)
    raise AssertionError(f"run {run_id} did not end")


def _events(c: Console, run_id: int) -> list[RunEvent]:
    assert c.sessions is not None
    with c.sessions() as s:
        return list(s.query(RunEvent).filter(RunEvent.run_id == run_id).order_by(RunEvent.id))


def _assert_ticks_complete(c: Console, run: Run) -> np.ndarray:
    assert c.sessions is not None
    rows = read_rows(c.sessions, run.id)
    assert rows.shape[0] == run.stored_ticks
    np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(rows.shape[0]))
    return rows


def _start(c: Console, protocol: StepProtocol, kind: ControllerKind = ControllerKind.TWO_DOF_MEC) -> int:
    assert c.manager is not None
    return c.manager.start(_sample(c), protocol, None, ControllerSettings(kind=kind))


def test_force_limit_aborts_the_run_holds_the_piezo_and_records_the_tick(make_console) -> None:  # type: ignore[no-untyped-def]
    # The 2-DOF controller without MEC overshoots by ~20 % on a 20 % stiffer fibril; a 0.55 µN limit catches it.
    rig = SimulatedRig(TwinParams(model_error=0.2))
    c = make_console(rig)
    run_id = _start(c, StepProtocol(step_uN=0.5, step_at_s=0.2, duration_s=1.5, force_limit_uN=0.55), ControllerKind.TWO_DOF)
    run = _wait_end(c, run_id)
    assert run.status == "aborted" and run.outcome == "limit"
    assert run.failure_reason == "force limit exceeded"
    rows = _assert_ticks_complete(c, run)
    hit = [e for e in _events(c, run_id) if e.kind == "limit"]
    assert len(hit) == 1 and hit[0].seq == rows.shape[0] - 1
    assert rows[-1, COL["f_n"]] > 0.55e-6  # the tick that broke the limit is stored
    assert rows.shape[0] < run.expected_ticks
    # Safe state "hold": the piezo is not commanded anywhere else afterwards.
    held = rows[-1, COL["x_p_cmd_m"]]
    time.sleep(0.2)
    assert c.loop is not None and c.loop.state.value == "idle"
    assert rig.true_position_m == pytest.approx(held, abs=2e-9)


def test_strain_limit_with_retract_moves_the_piezo_back_at_the_set_rate(make_console) -> None:  # type: ignore[no-untyped-def]
    rig = SimulatedRig(TwinParams())
    c = make_console(rig, retract_um_per_s=20.0)
    # 0.5 µN stretches a 50 µm fibril by ~3 %; a 1 % limit stops the run during the step.
    run_id = _start(c, StepProtocol(step_uN=0.5, step_at_s=0.2, duration_s=2.0, strain_limit_pct=1.0, on_limit="retract"))
    run = _wait_end(c, run_id)
    assert run.status == "aborted" and run.failure_reason == "strain limit exceeded"
    rows = _assert_ticks_complete(c, run)
    assert rows[-1, COL["strain"]] > 0.01
    x_stop = rows[-1, COL["x_p_cmd_m"]]
    x0 = rows[0, COL["x_p_m"]]
    distance = x_stop - x0
    assert distance > 0.3e-6
    time.sleep(distance / 20e-6 + 0.5)
    assert c.loop is not None and c.loop.state.value == "idle"
    assert rig.true_position_m == pytest.approx(x0, abs=20e-9)


def test_piezo_travel_limit_aborts(make_console) -> None:  # type: ignore[no-untyped-def]
    # The piezo can go only 0.5 µm past the slack position: a 0.5 µN step needs about 1.6 µm.
    rig = SimulatedRig(TwinParams(limits=RigLimits(x_min_m=0.0, x_max_m=10.5e-6)))
    c = make_console(rig)
    run = _wait_end(c, _start(c, StepProtocol(step_uN=0.5, step_at_s=0.2, duration_s=2.0)))
    assert run.status == "aborted" and "travel" in (run.failure_reason or "")
    rows = _assert_ticks_complete(c, run)
    assert rows[:, COL["x_p_cmd_m"]].max() <= 10.5e-6


@pytest.mark.parametrize("mode, reason", [("nan", "not a number"), ("stuck", "stuck")])
def test_sensor_faults_abort_with_the_tick(make_console, mode: str, reason: str) -> None:  # type: ignore[no-untyped-def]
    rig = FaultyTwin(TwinParams(), at=10**12, mode=mode)
    c = make_console(rig, stuck_ticks=50)
    assert c.loop is not None
    run_id = _start(c, StepProtocol(step_uN=0.5, step_at_s=0.2, duration_s=3.0))
    rig.at = rig.reads + 700  # fail 0.7 s after the start, during the run
    run = _wait_end(c, run_id)
    assert run.status == "aborted" and reason in (run.failure_reason or "")
    rows = _assert_ticks_complete(c, run)
    assert 400 < rows.shape[0] < 1000
    event = [e for e in _events(c, run.id) if e.kind == "limit"][0]
    assert event.seq == rows.shape[0] - 1
    # The controller was not fed the bad reading: its last command is the one before.
    assert np.isfinite(rows[:, COL["x_p_cmd_m"]]).all()


def test_estop_holds_within_two_ticks_needs_rearm_and_keeps_the_data(make_console) -> None:  # type: ignore[no-untyped-def]
    rig = SimulatedRig(TwinParams())
    c = make_console(rig)
    assert c.manager is not None and c.loop is not None
    run_id = _start(c, StepProtocol(step_uN=0.5, step_at_s=0.2, duration_s=5.0))
    time.sleep(0.6)
    c.manager.estop()
    run = _wait_end(c, run_id)
    assert run.status == "aborted" and run.outcome == "estop"
    latency = [e.data for e in _events(c, run_id) if e.kind == "estop"][0]
    assert latency is not None and 1.0 <= latency["latency_ticks"] <= 2.0
    rows = _assert_ticks_complete(c, run)
    assert 300 < rows.shape[0] < 5000
    assert c.loop.state.value == "estopped" and rig.held
    from app.errors import Conflict
    with pytest.raises(Conflict, match="re-arm"):
        _start(c, StepProtocol(duration_s=1.0, step_at_s=0.5))
    c.manager.rearm()
    time.sleep(0.05)
    assert c.loop.state.value == "idle" and not rig.held
    again = _wait_end(c, _start(c, StepProtocol(duration_s=0.5, step_at_s=0.2)))
    assert again.status == "completed"


@pytest.mark.parametrize("in_process", [False, True], ids=["loop thread", "loop process"])
def test_watchdog_fails_a_stalled_run_and_stops_the_rig(make_console, in_process: bool,  # type: ignore[no-untyped-def]
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    rig = StallingTwin(TwinParams(), stall_after=50, stall_s=0.08, arm_on_move_m=0.1e-6)  # 50 ticks into the step
    if in_process:
        # The loop's process unpickles this test's rig class: let it import this module.
        monkeypatch.setenv("PYTHONPATH", str(Path(__file__).resolve().parent))
    c = make_console(rig, watchdog_s=0.02, loop_process=in_process)
    assert c.loop is not None and c.manager is not None
    run = _wait_end(c, _start(c, StepProtocol(step_uN=0.5, step_at_s=1.0, duration_s=3.0)))
    assert run.status == "failed" and "watchdog" in (run.failure_reason or "")
    assert c.loop.state.value == "fault"
    if not in_process:
        assert rig.held  # the watchdog stopped the rig itself (in a process, the loop does on the fault)
    rows = _assert_ticks_complete(c, run)
    assert rows.shape[0] < run.expected_ticks
    assert c.watchdog is not None and c.watchdog.trips == 1
    c.manager.rearm()
    time.sleep(0.05)
    assert c.loop.state.value == "idle"


@pytest.mark.parametrize("kind", list(ControllerKind))
def test_rupture_is_detected_within_five_ticks_and_the_piezo_holds(make_console, kind: ControllerKind) -> None:  # type: ignore[no-untyped-def]
    from app.protocols import RampProtocol
    from hardware.sim import sample_twin_params

    # A 100 nm fibril breaks at σ_f = 100 MPa, i.e. 0.785 µN: a ramp to 2 µN breaks it on the way.
    rig = SimulatedRig(sample_twin_params(100e-9, 50e-6))
    c = make_console(rig)
    assert c.manager is not None and c.sessions is not None
    with c.sessions() as s:
        sample = Sample(label=f"R-{kind.value}", length_m=50e-6, diameter_m=100e-9)
        s.add(sample)
        s.commit()
        sid = sample.id
    # So soft a fibril (0.005–0.05 N/m) needs its own nominal for the feed-forward, and FB only needs
    # stronger gains than the paper's (K_i·k ≈ 0.1 s⁻¹ here) to follow a ramp.
    from controller.stability import sample_nominal

    gains = PIGains(kp_m_per_n=3.0, ki_m_per_n_s=300.0) if kind is ControllerKind.FB else PIGains()
    nominal = sample_nominal(100e-9, 50e-6, 300e6)
    run_id = c.manager.start(sid, RampProtocol(start_uN=0.1, preload_s=0.5, rate_uN_per_s=1.0, end_uN=2.0), None,
                             ControllerSettings(kind=kind, gains=gains, nominal=nominal))
    run = _wait_end(c, run_id)
    assert run.status == "completed" and run.outcome == "ruptured", run.failure_reason
    plant = rig.plant
    assert plant is not None and plant.ruptured  # type: ignore[attr-defined]
    rows = _assert_ticks_complete(c, run)
    from app.analysis import RunResults

    rupture = RunResults.model_validate(run.results).rupture_point()  # the analysis's: one copy per record
    assert rupture is not None and run.results.get("rupture") is None  # type: ignore[union-attr]
    # The twin's force drops to zero in the tick the fibril breaks; the console must notice within 5 ticks.
    f = rows[:, COL["f_n"]]
    peak = int(np.argmax(f))
    break_tick = peak + int(np.argmax(f[peak:] < 0.2 * f[peak]))
    detected_tick = rupture["seq"]
    assert break_tick > 0 and 0 <= detected_tick - break_tick <= 5
    assert rupture["force_n"] == pytest.approx(plant.rupture_force_n, rel=0.03)  # type: ignore[attr-defined]
    assert rupture["strain"] == pytest.approx(plant.rupture_strain, rel=0.05)  # type: ignore[attr-defined]
    # The run stopped at the rupture, well before the ramp's end, and the piezo held its last position.
    assert rows.shape[0] == detected_tick + 1 < run.expected_ticks
    assert rows[-1, COL["x_p_cmd_m"]] == rows[-2, COL["x_p_cmd_m"]]
    time.sleep(0.2)
    assert rig.true_position_m == pytest.approx(rows[-1, COL["x_p_cmd_m"]], abs=5e-9)


def test_a_failing_analysis_does_not_keep_the_run_active(make_console, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """If working out a run's figures raises, the run still ends with every tick and the rig takes the next run."""
    import app.runs.recorder as recorder_module

    def broken(*args: object) -> dict[str, object]:
        raise IndexError("index -1 is out of bounds for axis 0 with size 0")

    monkeypatch.setattr(recorder_module, "analyze_run", broken)
    c = make_console()
    protocol = StepProtocol(preload_uN=0.2, step_uN=0.3, step_at_s=0.1, duration_s=0.3)
    first = _wait_end(c, _start(c, protocol))
    approach = first.rig["approach"]  # the gentle start: from rest to the 0.2 µN preload at its rate
    n_approach = int(math.ceil(0.2e-6 / approach["rate_n_per_s"] / 1e-3))
    assert first.status == "completed" and first.stored_ticks == first.expected_ticks
    assert first.results is not None and first.expected_ticks == 300 + first.results["ticks"]["approach"]
    assert 0.9 * n_approach <= first.results["ticks"]["approach"] <= 1.1 * n_approach
    _assert_ticks_complete(c, first)
    assert "IndexError" in first.results["analysis"]["error"]
    # The figures that could be computed are kept: the whole record's.
    assert 0.4e-6 < first.results["max_force_n"] < 0.8e-6 and first.results["force_error_rms_n"] > 0
    assert c.manager is not None and c.manager.active_run_id is None
    second = _wait_end(c, _start(c, protocol))
    assert second.status == "completed" and second.stored_ticks == second.expected_ticks > 300


def test_a_creep_started_on_a_loaded_fibril_is_not_a_rupture(make_console) -> None:  # type: ignore[no-untyped-def]
    """A fibril left at 2.4 µN by one creep, then a creep with a 0.3 µN preload: the force falls fast to the
    preload (the MEC undershoots it), which is the loop at work; the rupture detector arms only once the force
    has reached and held that first setpoint, so the run completes and the sample stays intact."""
    from app.protocols import CreepProtocol
    from hardware.sim import sample_twin_params

    rig = SimulatedRig(sample_twin_params(200e-9, 50e-6))  # breaks at 3.14 µN: 2.4 µN is safe
    c = make_console(rig)
    assert c.manager is not None and c.sessions is not None
    sid = _sample(c)  # 200 nm × 50 µm, the twin's fibril
    mec = ControllerSettings(kind=ControllerKind.TWO_DOF_MEC)
    # Loaded by auto (no overshoot: the paper's MEC would overshoot 2.4 µN past the breaking force).
    loading = _wait_end(c, c.manager.start(sid, CreepProtocol(preload_uN=0.3, preload_s=0.3, hold_uN=2.4, hold_s=1.0),
                                           None, ControllerSettings()))
    assert loading.status == "completed" and loading.outcome is None
    f_rest, _ = rig.read()
    assert f_rest > 2.2e-6  # a run by hand ends where it is: the fibril stays loaded
    run = _wait_end(c, c.manager.start(sid, CreepProtocol(preload_uN=0.3, preload_s=1.0, hold_uN=1.0, hold_s=1.0),
                                       None, mec))
    rows = _assert_ticks_complete(c, run)
    f = rows[:, COL["f_n"]]
    n_approach = run.results["ticks"]["approach"]  # the gentle start: a ramp down to the preload at a bounded rate
    assert n_approach > 300
    assert f[0] > 2.2e-6 and f[:n_approach + 300].min() < 0.3e-6  # it did fall from 2.4 µN to the preload
    assert run.status == "completed" and run.outcome is None, (run.outcome, run.failure_reason)
    assert rows.shape[0] == run.expected_ticks
    assert not [e for e in _events(c, run.id) if e.kind == "ruptured"]
    with c.sessions() as s:
        sample = s.get(Sample, sid)
        assert sample is not None and sample.ruptured_at is None
    # The hold was reached and held: the fibril carried the creep force to the end.
    assert f[-100:].mean() == pytest.approx(1.0e-6, rel=0.05)
