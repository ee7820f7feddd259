"""The PI controller in its own servo, its target on a DAQ's analog output (`pi_daq`), against both simulators
wired as a lab wires them: the fake card's AO drives the GCS simulator's analog control input, the card's AI
reads the controller's position monitor, GCS carries only the supervisor's queries."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from gcs_simulator import GcsSimulator, ServoDynamics

import fake_nidaqmx as fake
from app.loop import COL, Rearm, Ring, StartRun
from app.loop.thread import LoopThread
from app.loop.tick import LoopPlan, StrainReference
from controller import ControllerSettings, build_controller, step
from hardware import Calibration, RigError
from hardware.daq import DaqSettings, NidaqmxIO
from hardware.gcs import GcsSettings
from hardware.pi_daq import PiDaqRig, PiDaqSettings

PERIOD_S = 1e-3
KC = 5.0
FORCE_N_PER_V = 1e-6
TMX_UM = 100.0
# The controller's analog control input takes 0..10 V over 0..TMX, and its monitor output gives the same.
CAL = Calibration(
    rig_name="pi-daq", calibrated_on="2026-12-01", kc_n_per_m=KC, kc_method="thermal tune",
    force_sensitivity_n_per_v=FORCE_N_PER_V, piezo_command_scale_m_per_v=TMX_UM * 1e-6 / 10,
    piezo_monitor_scale_m_per_v=TMX_UM * 1e-6 / 10, travel_min_m=0.0, travel_max_m=90e-6,
)
SLACK_UM = 20.0
K_SERIES = 0.5 * KC / (0.5 + KC)


class WiredCard(fake.FakeCard):
    """The card wired to the controller: AO → analog control input, monitor output → AI, force from the position."""

    def __init__(self, clock: fake.HostClock | fake.SimClock, sim: GcsSimulator) -> None:
        super().__init__(clock, force_volts=lambda x: max(x - SLACK_UM * 1e-6, 0.0) * K_SERIES / FORCE_N_PER_V)
        self.sim = sim

    def output(self, volts: float) -> None:
        self.sim.set_analog_target_volts(volts)

    def monitor_v(self) -> float:
        return self.sim.position_um / (TMX_UM / 10)

    @property  # type: ignore[override]
    def position_m(self) -> float:
        return self.sim.position_um * 1e-6 if hasattr(self, "sim") else 0.0

    @position_m.setter
    def position_m(self, value: float) -> None:
        pass  # the controller's servo sets it


def until(cond: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def events(loop: LoopThread, kind: str) -> list[Any]:
    return [e for e in tuple(loop.events) if e.kind == kind]


def make_sim(**kw: Any) -> GcsSimulator:
    kw.setdefault("analog_target_channel", 4)
    sim = GcsSimulator(model="E-727", tmx_um=TMX_UM, position_um=SLACK_UM, servo=ServoDynamics(300.0, 0.6), **kw)
    sim.start()
    return sim


def make_rig(monkeypatch: pytest.MonkeyPatch, sim: GcsSimulator, **kw: Any) -> tuple[PiDaqRig, WiredCard]:
    card = WiredCard(fake.HostClock(), sim)
    fake.install(monkeypatch, card)
    settings = PiDaqSettings(
        daq=DaqSettings(period_s=PERIOD_S, timing="hw_single_point"),
        gcs=GcsSettings(host="127.0.0.1", port=sim.port, timeout_s=0.5, controller_model="E-727"),
        target_input_channel=kw.pop("target_input_channel", 4), supervise_every_s=0.05, **kw)
    return PiDaqRig(settings, CAL, NidaqmxIO()), card


@pytest.fixture
def sim() -> Iterator[GcsSimulator]:
    s = make_sim()
    yield s
    s.stop()


def test_open_checks_and_records_the_controller_then_the_daq_alone_moves_the_piezo(
        monkeypatch: pytest.MonkeyPatch, sim: GcsSimulator) -> None:
    rig, card = make_rig(monkeypatch, sim)
    rig.open()
    loop = LoopThread(rig, Ring(20_000), PERIOD_S, realtime_priority=False)
    loop.start()
    try:
        assert loop.wait_ready() and rig.paced_by_hardware
        d = rig.describe()
        assert d["backend"] == "pi_daq" and d["controller"]["model"].startswith("E-727")
        assert d["controller"]["analog_target"] == "0x06000500 = 4" and d["controller"]["servo"] is True
        ctrl = build_controller(ControllerSettings(), PERIOD_S, CAL.travel_min_m, CAL.travel_max_m)
        queries = sim.queries
        loop.submit(StartRun(1, LoopPlan(ctrl, step(0.2e-6, 0.8e-6, 0.3, 1.5), StrainReference(100e-6, KC))))
        until(lambda: bool(events(loop, "ended")), timeout=15)
        ended, started = events(loop, "ended")[0], events(loop, "started")[0]
        assert ended.status == "completed", ended.reason
        rows = loop.ring.rows(started.ring_head, ended.ring_head)
        f = rows[:, COL["f_n"]]
        # the force reached through the controller's own servo: the DAQ's output moved the piezo
        assert np.mean(f[-200:]) == pytest.approx(1.0e-6, rel=0.02)
        assert sim.moves_um == []  # no MOV: the target came from the analog input
        # GCS carried the supervisor's few queries a round, not one per tick
        rounds = rig.supervision["rounds"]
        assert rounds >= 10 and sim.queries - queries <= 3 * rounds + 6
        assert sim.queries - queries < len(rows) / 10
        assert rig.supervision["tracking_error_max_m"] < 2e-6
    finally:
        loop.shutdown()
        rig.close()


@pytest.mark.parametrize(("target_param", "channel", "words"), [
    (0, 4, "is 0, so the analog control input is disabled and the controller would ignore the DAQ's output"),
    (5, 4, "is 5, a different input than the one the DAQ drives"),
    (4, 2, "target_input_channel 2 is not an analog input of the E-727"),
])
def test_a_controller_not_wired_for_the_daq_is_refused_with_the_manuals_words(
        monkeypatch: pytest.MonkeyPatch, target_param: int, channel: int, words: str) -> None:
    sim = make_sim(analog_target_channel=target_param)
    try:
        rig, card = make_rig(monkeypatch, sim, target_input_channel=channel)
        with pytest.raises(RigError) as err:
            rig.open()
        assert words in str(err.value)
        if channel == 4:
            assert "'ADC Channel for Target; if 0, then the analog control input is disabled for the axis'" in str(err.value)
            assert "E727T0005" in str(err.value) and "p. 93" in str(err.value)
        assert card.tasks_created == 0  # the DAQ was never opened
    finally:
        sim.stop()


@pytest.mark.parametrize("fault", ["err", "ovf", "gone"])
def test_what_the_supervisor_finds_faults_the_loop_and_rearm_recovers_once_the_controller_does(
        monkeypatch: pytest.MonkeyPatch, fault: str) -> None:
    sim = make_sim()
    port = sim.port
    rig, card = make_rig(monkeypatch, sim)
    rig.open()
    loop = LoopThread(rig, Ring(20_000), PERIOD_S, realtime_priority=False)
    loop.start()
    try:
        assert loop.wait_ready()
        if fault == "err":
            sim.inject("err", code=7, sticky=True)
            words = "reports error 7"
        elif fault == "ovf":
            sim.inject("ovf")
            words = "overflow"
        else:
            sim.stop()
            words = "lost the PI controller"
        until(lambda: loop.state.value == "fault")
        assert loop.is_alive() and rig.held and words in (loop.last_fault or "")
        loop.submit(Rearm())
        until(lambda: bool(events(loop, "rearm_failed")) or bool(events(loop, "rearmed")))
        assert loop.state.value == "fault" and events(loop, "rearm_failed")  # the controller is still wrong
        if fault == "gone":
            sim = GcsSimulator(model="E-727", tmx_um=TMX_UM, position_um=SLACK_UM, analog_target_channel=4,
                               servo=ServoDynamics(300.0, 0.6))
            sim.start(port)  # the controller is back at its address
            card.sim = sim
        else:
            sim.clear()
        loop.submit(Rearm())
        until(lambda: bool(events(loop, "rearmed")))
        assert loop.state.value == "idle" and loop.last_fault is None and rig.supervisor_fault is None
        reads = card.reads
        time.sleep(0.2)
        assert card.reads > reads + 100 and loop.state.value == "idle"  # holding again, supervised
    finally:
        loop.shutdown()
        rig.close()
        sim.stop()


def test_a_wrong_analog_scaling_shows_as_a_tracking_error_fault(monkeypatch: pytest.MonkeyPatch, sim: GcsSimulator) -> None:
    """The controller's analog input scaled 0..10 V over 0..50 µm, the calibration says 0..100 µm: POS? and the
    DAQ's command disagree once the piezo is away from 0, and the supervisor says so."""
    sim.analog_target_um_per_v = TMX_UM / 20
    rig, _ = make_rig(monkeypatch, sim)
    rig.open()
    loop = LoopThread(rig, Ring(20_000), PERIOD_S, realtime_priority=False)
    loop.start()
    try:
        until(lambda: loop.state.value == "fault")
        assert "tracking error" in (loop.last_fault or "") and "scaling" in (loop.last_fault or "")
    finally:
        loop.shutdown()
        rig.close()


def test_rig_check_on_pi_daq_reports_the_controller_and_the_daq_clock(
        monkeypatch: pytest.MonkeyPatch, sim: GcsSimulator, tmp_path: Any, capsys: pytest.CaptureFixture[str]) -> None:
    """`fibril rig check --backend pi_daq`: the controller's checked configuration, the DAQ's sample clock pacing
    the ticks and none missed, GCS flags landing in the nested settings. The card runs on simulated time, so
    that a busy test machine cannot make it miss a clock edge."""
    import json

    from app.cli import main

    card = WiredCard(fake.SimClock(), sim)
    fake.install(monkeypatch, card)
    cal, settings = tmp_path / "cal.json", tmp_path / "pi_daq.json"
    cal.write_text(CAL.model_dump_json())
    settings.write_text(json.dumps({"target_input_channel": 4, "daq": {"timing": "hw_single_point"},
                                    "gcs": {"controller_model": "E-727"}}))
    code = main(["rig", "check", "--backend", "pi_daq", "--host", "127.0.0.1", "--port", str(sim.port),
                 "--settings", str(settings), "--calibration", str(cal), "--ticks", "200", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0, report["problem"]
    d = report["describe"]
    assert d["backend"] == "pi_daq" and d["paced_by_hardware"] is True and d["missed_samples"] == 0
    assert d["controller"]["analog_target"] == "0x06000500 = 4"
    assert report["link"]["ticks"] == 200 and len(card.read_edges) >= 200
    assert set(np.diff(np.array(card.read_edges)).tolist()) == {1}
    assert sim.moves_um == []
