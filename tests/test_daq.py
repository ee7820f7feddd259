"""DAQ backend: scaling, clamping and calibration use through a fake NI-DAQmx seam; real devices behind `hardware`."""

from __future__ import annotations

import datetime
import math
import os
import time

import pytest
from daq_fake import FakeDaqIO

from hardware import RigError
from hardware.calibration import Calibration
from hardware.daq import DaqRig, DaqSettings

CAL = Calibration(
    rig_name="daq test rig",
    calibrated_on=datetime.date(2026, 3, 2),
    kc_n_per_m=5.0,
    kc_uncertainty_n_per_m=0.1,
    kc_method="thermal tune",
    force_sensitivity_n_per_v=2e-6,
    force_offset_v=0.05,
    piezo_command_scale_m_per_v=10e-6,
    piezo_command_offset_v=0.2,
    piezo_monitor_scale_m_per_v=10e-6,
    piezo_monitor_offset_v=0.1,
    travel_min_m=0.0,
    travel_max_m=80e-6,
)


def make(io: FakeDaqIO, cal: Calibration = CAL, **kw: object) -> DaqRig:
    return DaqRig(DaqSettings(**kw), cal, io)  # type: ignore[arg-type]


def test_read_converts_monitor_and_force_volts_with_the_calibration() -> None:
    io = FakeDaqIO(position_m=30e-6, force_volts=lambda _x: 1.05)
    rig = make(io)
    rig.open()
    f, x = rig.read()
    assert x == pytest.approx(30e-6, rel=1e-12)  # monitor 3.1 V; 10 µm/V × (3.1 − 0.1) V
    assert f == pytest.approx(2e-6, rel=1e-12)  # 2 µN/V × (1.05 − 0.05) V
    rig.close()


def test_a_different_calibration_changes_the_reading_not_the_truth() -> None:
    io = FakeDaqIO(position_m=30e-6, force_volts=lambda _x: 1.05)
    cal = CAL.model_copy(update={"piezo_monitor_scale_m_per_v": 11e-6, "force_sensitivity_n_per_v": 3e-6})
    rig = make(io, cal)
    rig.open()
    # open() read 3.1 V as 11 µm/V × 3.0 V = 33 µm and held that: 3.5 V to the (true 10 µm/V) amplifier,
    # so the piezo truly sits at 33 µm, the monitor gives 3.4 V and the rig reads 11 µm/V × 3.3 V.
    assert io.started_with == pytest.approx(3.5)
    assert io.position_m == pytest.approx(33e-6)
    f, x = rig.read()
    assert x == pytest.approx(36.3e-6, rel=1e-12)
    assert f == pytest.approx(3e-6, rel=1e-12)  # 3 µN/V × (1.05 − 0.05) V
    rig.close()


def test_command_writes_the_amplifier_voltage_of_the_calibration() -> None:
    io = FakeDaqIO()
    rig = make(io)
    rig.open()
    rig.command(30e-6)
    assert io.written[-1] == pytest.approx(3.2)  # 30 µm / (10 µm/V) + 0.2 V
    assert rig.read()[1] == pytest.approx(30e-6)
    rig.close()


def test_open_holds_the_position_the_monitor_reads() -> None:
    io = FakeDaqIO(position_m=22e-6)
    rig = make(io)
    rig.open()
    assert io.started_with == pytest.approx(2.4)  # 22 µm / (10 µm/V) + 0.2 V: no jump at start
    rig.command(float("nan"))
    assert io.written == [pytest.approx(2.4)]
    assert io.position_m == pytest.approx(22e-6)
    rig.close()


def test_commands_are_clamped_to_the_calibrated_travel() -> None:
    io = FakeDaqIO()
    rig = make(io)
    rig.open()
    rig.command(120e-6)
    assert io.written[-1] == pytest.approx(8.2)  # 80 µm
    rig.command(-5e-6)
    assert io.written[-1] == pytest.approx(0.2)  # 0 µm
    rig.close()


def test_commands_are_clamped_to_the_analog_output_range() -> None:
    io = FakeDaqIO()
    rig = make(io, ao_max_v=5.0)
    rig.open()
    assert rig.limits.x_max_m == pytest.approx(48e-6)  # (5 − 0.2) V × 10 µm/V, inside the 80 µm travel
    rig.command(60e-6)
    assert io.written[-1] == pytest.approx(5.0)
    rig.close()


def test_inverting_amplifier_is_scaled_and_clamped_the_right_way_round() -> None:
    # x = −10 µm/V · (V − 10 V): 0 µm at 10 V, 100 µm at 0 V
    io = FakeDaqIO(amp_m_per_v=-10e-6, amp_offset_v=10.0, position_m=20e-6)
    cal = CAL.model_copy(update={"piezo_command_scale_m_per_v": -10e-6, "piezo_command_offset_v": 10.0})
    rig = make(io, cal)
    rig.open()
    assert (rig.limits.x_min_m, rig.limits.x_max_m) == pytest.approx((0.0, 80e-6))
    rig.command(30e-6)
    assert io.written[-1] == pytest.approx(7.0)
    rig.command(90e-6)
    assert io.written[-1] == pytest.approx(2.0)  # clamped to 80 µm
    rig.close()


def test_ao_range_outside_the_travel_is_refused() -> None:
    io = FakeDaqIO()
    cal = CAL.model_copy(update={"piezo_command_offset_v": 9.0, "travel_max_m": 5e-6})
    with pytest.raises(RigError, match="outside the calibrated travel"):
        make(io, cal, ao_min_v=9.8, ao_max_v=10.0).open()
    assert io.opens == 0


def test_calibration_without_piezo_scales_is_refused() -> None:
    cal = CAL.model_copy(update={"piezo_command_scale_m_per_v": None})
    with pytest.raises(RigError, match="needs piezo command and monitor scales.*no piezo command scale"):
        make(FakeDaqIO(), cal).open()


def test_nan_and_stop_keep_writing_the_held_voltage() -> None:
    io = FakeDaqIO()
    rig = make(io)
    rig.open()
    rig.command(40e-6)
    rig.command(math.nan)
    rig.stop()
    rig.stop()
    rig.command(70e-6)
    assert io.written == pytest.approx([4.2, 4.2, 4.2])
    rig.rearm()
    rig.command(70e-6)
    assert io.written[-1] == pytest.approx(7.2)
    rig.close()
    rig.close()
    assert io.closes == 1
    with pytest.raises(RigError, match="not open"):
        rig.read()


def test_late_sample_clocks_are_counted_as_the_driver_reports_them() -> None:
    io = FakeDaqIO(late_reads={3, 7})
    rig = make(io)
    rig.open()
    assert rig.paced_by_hardware
    for _ in range(10):
        rig.read()
        rig.command(20e-6)
    assert rig.late_ticks == 2
    d = rig.describe()
    assert d["late_ticks"] == 2 and d["paced_by_hardware"] is True
    rig.close()


def test_check_link_refuses_missed_sample_clocks() -> None:
    io = FakeDaqIO(late_reads={5})
    rig = make(io)
    rig.open()
    with pytest.raises(RigError, match="missed 1 of 20 sample clocks at 1000 Hz"):
        rig.check_link(ticks=20)
    rig.close()


def test_check_link_refuses_slow_on_demand_io_with_the_figure() -> None:
    io = FakeDaqIO(hardware_timed=False, read_delay_s=2e-3)
    rig = make(io, timing="on_demand")
    rig.open()
    with pytest.raises(RigError, match=r"on-demand I/O on Dev1 is too slow for a 1000 Hz loop: one tick takes \d"):
        rig.check_link(ticks=10)
    stats = rig.link_check
    assert stats is not None and stats.median_s >= 2e-3
    assert rig.check_link(period_s=0.1, ticks=10).ticks == 10  # fine for a 10 Hz loop
    rig.close()


def test_driver_error_is_a_rig_fault() -> None:
    io = FakeDaqIO(fail_read_at=2)
    rig = make(io)
    rig.open()
    rig.read()
    rig.read()
    with pytest.raises(RigError, match="device not responding"):
        rig.read()
    assert rig.held and rig.fault is not None
    rig.close()
    assert io.closes == 1


def test_describe_names_backend_device_timing_and_calibration() -> None:
    rig = make(FakeDaqIO(), device="PXI1Slot2")
    rig.open()
    d = rig.describe()
    assert d["backend"] == "daq"
    assert d["settings"]["device"] == "PXI1Slot2"
    assert d["io"]["timing"] == "hw_single_point"
    assert d["calibration"] == CAL.model_dump(mode="json")
    rig.close()


# -- real driver and device (skipped where neither exists) -------------------------------------
def _daq_device() -> str:
    nidaqmx = pytest.importorskip("nidaqmx", reason="nidaqmx is not installed (pip install -e '.[daq]')")
    try:
        nidaqmx.system.System.local().driver_version
    except Exception as exc:  # noqa: BLE001 - DaqNotFoundError when the NI driver is absent
        pytest.skip(f"NI-DAQmx driver not found: {exc}")
    device = os.environ.get("FIBRIL_DAQ_DEVICE")
    if not device:
        pytest.skip("no DAQ device: set FIBRIL_DAQ_DEVICE (a simulated device made in NI MAX will do)")
    return device


@pytest.mark.hardware
def test_device_on_demand_ticks_read_finite_values_and_release() -> None:
    rig = DaqRig(DaqSettings(device=_daq_device(), timing="on_demand"), CAL)
    rig.open()
    for _ in range(20):
        f, x = rig.read()
        assert math.isfinite(f) and math.isfinite(x)
        rig.command(x)
    assert rig.describe()["io"]["driver"].startswith("NI-DAQmx")
    rig.close()
    rig.close()


@pytest.mark.hardware
def test_device_sample_clock_paces_the_ticks() -> None:
    rig = DaqRig(DaqSettings(device=_daq_device(), timing="auto", period_s=1e-3), CAL)
    rig.open()
    try:
        if not rig.paced_by_hardware:
            pytest.skip(f"device has no hardware-timed single point: {rig.describe()['io']['fallback']}")
        rig.read()
        t0 = time.perf_counter()
        for _ in range(200):
            _, x = rig.read()
            rig.command(x)
        elapsed = time.perf_counter() - t0
        assert elapsed == pytest.approx(0.2, rel=0.2)
    finally:
        rig.close()
