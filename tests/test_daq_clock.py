"""The DAQ-paced loop on a simulated card (tests/fake_nidaqmx.py) whose crystal runs off the host's clock.

`NidaqmxIO` runs unchanged against the fake nidaqmx; the loop is the console's `LoopThread`.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import nidaqmx
import nidaqmx.stream_readers
import nidaqmx.stream_writers
import nidaqmx.system
import nidaqmx.task
import nidaqmx.task.collections

import fake_nidaqmx as fake
from app.loop import COL, Ring, StartRun
from app.loop.messages import Rearm
from app.loop.thread import LoopThread
from app.loop.tick import LoopPlan, StrainReference
from controller import ControllerSettings, Hold, Program, build_controller
from hardware import Calibration, ClockPaced, Rig
from hardware.daq import DaqRig, DaqSettings
from hardware.daq.clock import EdgeTracker
from hardware.daq.io import NidaqmxIO

PERIOD_S = 1e-3
KC = 5.0  # N/m
FORCE_N_PER_V = 1e-6  # 1 µN/V
CAL = Calibration(
    rig_name="daq-test", calibrated_on="2026-12-01", kc_n_per_m=KC, kc_method="thermal tune",
    force_sensitivity_n_per_v=FORCE_N_PER_V, piezo_command_scale_m_per_v=10e-6, piezo_monitor_scale_m_per_v=10e-6,
    travel_min_m=0.0, travel_max_m=90e-6,
)
K_FIBRIL = 0.5  # N/m, a spring between the piezo and the cantilever
SLACK_M = 20e-6


def spring_force_volts(x_m: float) -> float:
    """Sensor volts of a fibril in series with the cantilever, taut beyond SLACK_M."""
    k = K_FIBRIL * KC / (K_FIBRIL + KC)
    return max(x_m - SLACK_M, 0.0) * k / FORCE_N_PER_V


def card(clock: fake.HostClock | fake.SimClock, **kw: Any) -> fake.FakeCard:
    return fake.FakeCard(clock, position_m=SLACK_M, force_volts=spring_force_volts, **kw)


def daq_rig(monkeypatch: pytest.MonkeyPatch, c: fake.FakeCard, timing: str = "hw_single_point") -> DaqRig:
    fake.install(monkeypatch, c)
    settings = DaqSettings(device=c.name, period_s=PERIOD_S, timing=timing, force_max_n=20e-6)  # type: ignore[arg-type]
    rig = DaqRig(settings, CAL, NidaqmxIO(clock=c.clock.now_ns))
    rig.open()
    return rig


def start_loop(rig: Rig, clock: fake.HostClock | fake.SimClock, ring: Ring) -> LoopThread:
    kw: dict[str, Any] = {"clock": clock.now_ns, "sleep": clock.sleep, "spin_ns": 0} if clock.simulated else {}
    loop = LoopThread(rig, ring, PERIOD_S, realtime_priority=False, **kw)
    loop.start()
    assert loop.wait_ready()
    return loop


def hold_run(loop: LoopThread, run_id: int, force_n: float, seconds: float) -> None:
    ctrl = build_controller(ControllerSettings(), PERIOD_S, CAL.travel_min_m, CAL.travel_max_m)
    loop.submit(StartRun(run_id, LoopPlan(ctrl, Program([Hold(force_n, seconds)]), StrainReference(100e-6, KC))))


def events(loop: LoopThread, kind: str) -> list[Any]:
    return [e for e in tuple(loop.events) if e.kind == kind]  # tuple(): one atomic copy of the deque


def until(cond: Callable[[], bool], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


class HostPacedDaq:
    """The same rig with its clock pacing hidden: the loop then sleeps to host deadlines before each read,
    as it did before the DAQ could pace it."""

    backend = "daq"
    virtual_time = False

    def __init__(self, rig: DaqRig) -> None:
        self.rig, self.limits, self.period_s = rig, rig.limits, rig.period_s
        self.read, self.command, self.stop, self.rearm = rig.read, rig.command, rig.stop, rig.rearm
        self.open, self.close, self.describe = rig.open, rig.close, rig.describe

    @property
    def held(self) -> bool:
        return self.rig.held


# -- the fake is nidaqmx 1.7's public API --------------------------------------------------------------------
@pytest.mark.parametrize(("fake_obj", "real_obj"), [
    (fake.Task.__init__, nidaqmx.Task.__init__),
    (fake.Task.start, nidaqmx.Task.start),
    (fake.Task.stop, nidaqmx.Task.stop),
    (fake.Task.close, nidaqmx.Task.close),
    (fake.AIChannelCollection.add_ai_voltage_chan, nidaqmx.task.collections.AIChannelCollection.add_ai_voltage_chan),
    (fake.AOChannelCollection.add_ao_voltage_chan, nidaqmx.task.collections.AOChannelCollection.add_ao_voltage_chan),
    (fake.Timing.cfg_samp_clk_timing, nidaqmx.task.Timing.cfg_samp_clk_timing),
    (fake.AnalogMultiChannelReader.__init__, nidaqmx.stream_readers.AnalogMultiChannelReader.__init__),
    (fake.AnalogMultiChannelReader.read_one_sample, nidaqmx.stream_readers.AnalogMultiChannelReader.read_one_sample),
    (fake.AnalogSingleChannelWriter.__init__, nidaqmx.stream_writers.AnalogSingleChannelWriter.__init__),
    (fake.AnalogSingleChannelWriter.write_one_sample, nidaqmx.stream_writers.AnalogSingleChannelWriter.write_one_sample),
    (fake.System.local, nidaqmx.system.System.local),
], ids=lambda f: getattr(f, "__qualname__", "?"))
def test_each_call_the_fake_offers_has_nidaqmx_1_7s_signature(fake_obj: Any, real_obj: Any) -> None:
    def shape(f: Any) -> list[tuple[str, Any]]:
        return [(p.name, p.kind) for p in inspect.signature(f).parameters.values()]
    assert shape(fake_obj) == shape(real_obj)


@pytest.mark.parametrize(("fake_cls", "real_cls", "name"), [
    (fake.Task, nidaqmx.Task, "ai_channels"), (fake.Task, nidaqmx.Task, "ao_channels"),
    (fake.Task, nidaqmx.Task, "timing"), (fake.Task, nidaqmx.Task, "in_stream"), (fake.Task, nidaqmx.Task, "out_stream"),
    (fake.InStream, nidaqmx.task.InStream, "total_samp_per_chan_acquired"),
    (fake.Timing, nidaqmx.task.Timing, "samp_timing_type"),
    (fake.System, nidaqmx.system.System, "driver_version"), (fake.System, nidaqmx.system.System, "devices"),
])
def test_each_property_the_fake_offers_is_a_property_of_nidaqmx_1_7(fake_cls: type, real_cls: type, name: str) -> None:
    assert isinstance(inspect.getattr_static(real_cls, name), property)
    assert isinstance(inspect.getattr_static(fake_cls, name), property)


# -- the edge tracker -------------------------------------------------------------------------------------
@pytest.mark.parametrize("ppm", [-50.0, 0.0, 50.0])
def test_edge_tracker_lateness_is_the_latency_above_the_lowest_and_does_not_grow(ppm: float) -> None:
    """Returns at edge n·T(1+ppm) plus a random latency ≥ 8 µs: the reported lateness stays the latency
    minus about its minimum, in the tenth minute as in the first."""
    rng = np.random.default_rng(3)
    n = 600_000
    period = 1e6 * (1 + ppm * 1e-6)  # ns
    latency = 8_000 + rng.exponential(6_000, n)
    t = (np.arange(n) * period + latency).astype(np.int64) + 10**12
    tracker = EdgeTracker(1e-3)
    late = np.array([tracker.update(int(ti)) for ti in t])
    first, last = late[1_000:60_000], late[-60_000:]
    assert np.median(last) == pytest.approx(np.median(first), abs=2e-6)
    assert late.max() < 0.2e-3
    assert tracker.period_ns == pytest.approx(period, rel=1e-7)


# -- ten minutes paced by the DAQ's clock, 50 ppm off the host's ----------------------------------------------
@pytest.mark.parametrize("ppm", [50.0, -50.0])
def test_ten_minutes_paced_by_a_daq_clock_50_ppm_off_miss_no_sample(monkeypatch: pytest.MonkeyPatch, ppm: float) -> None:
    """600 s of simulated time at 1 kHz: one read per sample clock, no sample missed, no write late,
    every tick kept in order, lateness in the last minute no worse than in the first."""
    clock = fake.SimClock()
    c = card(clock, ppm=ppm)
    rig = daq_rig(monkeypatch, c)
    assert isinstance(rig, ClockPaced) and rig.paced_by_hardware
    seconds = 600.0
    ring = Ring(int(seconds / PERIOD_S) + 10_000)
    loop = start_loop(rig, clock, ring)
    try:
        hold_run(loop, 1, 1e-6, seconds)
        until(lambda: bool(events(loop, "ended")), timeout=900)
    finally:
        loop.shutdown()
        rig.close()
    started, ended = events(loop, "started")[0], events(loop, "ended")[0]
    assert ended.status == "completed"
    rows = ring.rows(started.ring_head, ended.ring_head)
    n = int(round(seconds / PERIOD_S))
    np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(n))
    # the card's own account: every edge read once, in order, and written once
    edges = np.array(c.read_edges)
    np.testing.assert_array_equal(np.diff(edges), 1)
    assert c.edges_without_write == 0 and not c.ao_started_after_clock
    assert rig.missed_samples == 0 and rig.late_ticks == 0 and rig.late_writes == 0
    # lateness on the DAQ's clock: bounded by the wake-up latency, and not growing
    late = rows[:, COL["late_s"]]
    minute = int(60 / PERIOD_S)
    assert np.median(late[-minute:]) == pytest.approx(np.median(late[1_000:minute]), abs=2e-6)
    assert late.max() < max(clock.latencies) * 1e-9
    # the host's measure of the DAQ's period shows the offset the card has
    assert rig.describe()["clock_period_s"] == pytest.approx(PERIOD_S * (1 - ppm * 1e-6), rel=2e-6)
    # and the run held its force
    f = rows[-minute:, COL["f_n"]]
    assert np.mean(f) == pytest.approx(1e-6, rel=1e-3)


def _host_paced_hold(monkeypatch: pytest.MonkeyPatch, ppm: float, seconds: float = 120.0) -> tuple[DaqRig, fake.FakeCard, LoopThread]:
    """A hold of `seconds` on a card `ppm` off the host, with the loop sleeping to host deadlines (simulated time)."""
    clock = fake.SimClock()
    c = card(clock, ppm=ppm)
    rig = daq_rig(monkeypatch, c)
    loop = start_loop(HostPacedDaq(rig), clock, Ring(int(seconds / PERIOD_S) + 80_000))
    try:
        hold_run(loop, 1, 1e-6, seconds)
        until(lambda: bool(events(loop, "ended")), timeout=300)
    finally:
        loop.shutdown()
        rig.close()
    return rig, c, loop


def test_host_deadlines_on_a_fast_daq_clock_miss_samples(monkeypatch: pytest.MonkeyPatch) -> None:
    """The contrast: sleeping to host deadlines and then waiting for a clock 50 ppm fast loses one sample
    every 20 s, as the card counts it."""
    rig, c, _ = _host_paced_hold(monkeypatch, 50.0)
    assert rig.missed_samples >= 5  # 120 s × 50e-6 / 1 ms = 6
    assert np.count_nonzero(np.diff(np.array(c.read_edges)) > 1) >= 5


def test_host_deadlines_on_a_slow_daq_clock_fall_behind_for_good(monkeypatch: pytest.MonkeyPatch) -> None:
    """A clock 50 ppm slow: each read waits for an edge after the host's deadline, so the loop's lateness
    against its own deadlines grows by 50 µs a second."""
    _, _, loop = _host_paced_hold(monkeypatch, -50.0)
    started = events(loop, "started")[0]
    late = loop.ring.rows(started.ring_head, started.ring_head + 120_000)[:, COL["late_s"]]
    assert late[-1000:].min() > 4e-3  # 120 s × 50e-6 = 6 ms behind at the end


# -- what the DAQ reports: late ticks, errors, a device gone and back --------------------------------------------
def test_a_stalled_host_gives_a_late_read_that_is_counted_and_the_run_goes_on(monkeypatch: pytest.MonkeyPatch) -> None:
    """A 3.5 ms stall before read 2000, which comes ~0.13 ms after its tick's edge e: edges e+1 and e+2 pass
    with no read of their own and the read gets e+3's sample, late (-209800). Counted as one late tick and
    two missed samples; the run completes with every tick, and the lateness column shows the stall."""
    clock = fake.SimClock()
    c = card(clock)
    c.stall_at_read[2_000] = 3.5e-3
    rig = daq_rig(monkeypatch, c)
    ring = Ring(20_000)
    loop = start_loop(rig, clock, ring)
    try:
        hold_run(loop, 1, 1e-6, 5.0)
        until(lambda: bool(events(loop, "ended")), timeout=60)
    finally:
        loop.shutdown()
        rig.close()
    ended = events(loop, "ended")[0]
    assert ended.status == "completed" and loop.state.value == "idle"
    assert rig.late_ticks == 1 and rig.missed_samples == 2
    assert ended.data["clock"] == {"late_ticks": 1, "missed_samples": 2, "late_writes": 0}  # the run's own account
    assert sorted(np.diff(np.array(c.read_edges)))[-2:] == [1, 3]  # one jump, of three edges
    started = events(loop, "started")[0]
    rows = ring.rows(started.ring_head, ended.ring_head)
    np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(5_000))
    assert rows[:, COL["late_s"]].max() > 2.5e-3


@pytest.mark.parametrize("where", ["read", "write"])
def test_a_driver_error_in_a_run_faults_the_console_keeps_every_tick_and_rearm_restarts_the_tasks(
        monkeypatch: pytest.MonkeyPatch, where: str) -> None:
    clock = fake.HostClock()
    c = card(clock)
    rig = daq_rig(monkeypatch, c)
    ring = Ring(20_000)
    loop = start_loop(rig, clock, ring)
    try:
        hold_run(loop, 1, 1e-6, 10.0)
        until(lambda: bool(events(loop, "started")), timeout=10)
        table = c.fail_read if where == "read" else c.fail_write
        table[(c.reads if where == "read" else c.writes) + 300] = fake.TRANSFER_ABORTED
        until(lambda: bool(events(loop, "ended")), timeout=10)
        ended, started = events(loop, "ended")[0], events(loop, "started")[0]
        assert ended.status == "failed" and ended.data["outcome"] == "fault"
        assert "-50405" in ended.reason and f"NI-DAQmx {where} failed" in ended.reason
        assert loop.state.value == "fault" and loop.is_alive() and rig.held
        assert loop.last_fault is not None and "-50405" in loop.last_fault
        rows = ring.rows(started.ring_head, ended.ring_head)
        np.testing.assert_array_equal(rows[:, COL["seq"]], np.arange(len(rows)))
        assert len(rows) == ended.data["seq"] >= 299  # every tick before the failing one
        heartbeat = loop.status.fields.heartbeat_ns
        time.sleep(0.05)
        assert loop.status.fields.heartbeat_ns > heartbeat  # the loop keeps ticking in FAULT
        tasks = c.tasks_created
        loop.submit(Rearm())
        until(lambda: bool(events(loop, "rearmed")) or bool(events(loop, "rearm_failed")), timeout=10)
        assert events(loop, "rearmed") and loop.state.value == "idle"
        assert c.tasks_created == tasks + 2  # new AI and AO tasks
        reads = c.reads
        time.sleep(0.1)
        assert c.reads > reads + 50  # holding again, paced by the card
    finally:
        loop.shutdown()
        rig.close()


def test_a_device_that_drops_off_leaves_fault_until_it_is_back(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = fake.HostClock()
    c = card(clock)
    rig = daq_rig(monkeypatch, c)
    loop = start_loop(rig, clock, Ring(10_000))
    try:
        c.gone_at_read = c.reads + 100
        until(lambda: loop.state.value == "fault", timeout=10)
        assert "-201003" in (loop.last_fault or "") and rig.held
        loop.submit(Rearm())
        until(lambda: bool(events(loop, "rearm_failed")), timeout=10)
        assert loop.state.value == "fault" and "re-arm failed" in (loop.last_fault or "")
        assert "-201003" in (loop.last_fault or "")
        c.plug_in()
        loop.submit(Rearm())
        until(lambda: bool(events(loop, "rearmed")), timeout=10)
        assert loop.state.value == "idle" and loop.last_fault is None and not rig.held
    finally:
        loop.shutdown()
        rig.close()


def test_hardware_timing_the_card_refuses_falls_back_to_on_demand_and_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    c = card(fake.HostClock(), hwtsp=False)
    rig = daq_rig(monkeypatch, c, timing="auto")
    try:
        assert not rig.paced_by_hardware
        io = rig.describe()["io"]
        assert io["timing"] == "on_demand" and "-200077" in io["fallback"]
        f, x = rig.read()
        assert x == pytest.approx(SLACK_M, abs=1e-9) and f == pytest.approx(0.0)
    finally:
        rig.close()


# -- the whole console on the DAQ path ---------------------------------------------------------------------
def test_the_console_on_a_daq_card_faults_on_a_driver_error_says_why_and_comes_back(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Any) -> None:
    """Through the API: a step run on the card, a driver error mid-run → the run failed with every tick
    stored, health "fault" naming the NI-DAQmx code, a re-arm restarts the tasks, and the next run completes."""
    from fastapi.testclient import TestClient

    from api_util import sample, step
    from app.api import create_app
    from app.console import Console
    from conftest import in_process_settings, wait_status

    c = card(fake.HostClock())
    rig = daq_rig(monkeypatch, c)
    rig.close()  # the console opens it
    settings = in_process_settings(tmp_path / "data", admission_overshoot_pct=None)
    with TestClient(create_app(settings, Console(settings, rig=rig))) as client:
        assert client.get("/api/rig").json()["rig"]["backend"] == "daq"
        s = sample(client, "daq-1", length_um=100.0, diameter_nm=200.0)
        r = client.post("/api/runs", json={"sample_id": s["id"], "protocol": step(duration_s=5.0)})
        assert r.status_code == 201, r.text
        run = r.json()
        wait_status(client, run["id"], {"running"}, timeout=10)
        c.fail_read[c.reads + 500] = fake.TRANSFER_ABORTED
        ended = wait_status(client, run["id"], {"failed", "completed", "aborted"}, timeout=15)
        assert ended["status"] == "failed" and "-50405" in str(ended["failure_reason"])
        health = client.get("/api/health").json()
        assert health["status"] == "fault" and health["loop_alive"] and health["rig_state"] == "fault"
        assert "-50405" in health["reason"] and "NI-DAQmx read failed" in health["reason"]
        assert rig.held
        data = client.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()
        seq = np.array(data["data"]["seq"])
        np.testing.assert_array_equal(seq, np.arange(len(seq)))
        assert len(seq) >= 500 and len(seq) == client.get(f"/api/runs/{run['id']}").json()["stored_ticks"]
        r = client.post("/api/rig/rearm")
        assert r.status_code == 200, r.text
        assert client.get("/api/health").json()["status"] == "ok"
        again = client.post("/api/runs", json={"sample_id": s["id"], "protocol": step()}).json()
        done = wait_status(client, again["id"], {"completed", "failed", "aborted"}, timeout=15)
        assert done["status"] == "completed"
        clock = client.get(f"/api/runs/{again['id']}").json()["timing"]["device_clock"]  # what the card counted
        assert set(clock) == {"late_ticks", "missed_samples", "late_writes"} and min(clock.values()) >= 0
