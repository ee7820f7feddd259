"""GCS backend against the GCS controller simulator over a real TCP socket: parsing, limits, errors, timing."""

from __future__ import annotations

import re
import socket
from collections.abc import Iterator

import pytest
from gcs_simulator import GcsSimulator
from gcs_simulator import calibration as gcs_calibration

from hardware import RigError
from hardware.calibration import Calibration
from hardware.gcs import GcsRig, GcsSettings

CAL = gcs_calibration("gcs test rig")


def spring(x_um: float) -> float:
    """Force-sensor volts of a spring: 0.05 V at rest, 0.1 V per µm beyond 10 µm."""
    return 0.05 + 0.1 * max(x_um - 10.0, 0.0)


@pytest.fixture
def sim() -> Iterator[GcsSimulator]:
    with GcsSimulator(tmx_um=90.0, analog_input=spring) as s:
        yield s


def make(sim: GcsSimulator, cal: Calibration = CAL, **kw: object) -> GcsRig:
    # The simulator shares this process's GIL, so link timing is only asserted where a test is about it.
    opts: dict[str, object] = {"host": "127.0.0.1", "port": sim.port, "check_link_on_open": False}
    opts.update(kw)
    return GcsRig(GcsSettings(**opts), cal)  # type: ignore[arg-type]


def test_force_and_position_come_from_the_controller_answers_scaled_by_the_calibration(sim: GcsSimulator) -> None:
    rig = make(sim)
    rig.open()
    rig.command(30e-6)
    f, x = rig.read()
    assert x == pytest.approx(30e-6, rel=1e-9)
    # 0.05 + 0.1·(30 − 10) = 2.05 V; (2.05 − 0.05) V × 2 µN/V = 4 µN
    assert f == pytest.approx(4e-6, rel=1e-9)
    rig.close()


def test_normalised_force_input_reads_the_same_force(sim: GcsSimulator) -> None:
    rig = make(sim, force_query="TNS?", force_units_per_volt=10.0)  # TNS? spans −100..100 over ±10 V
    rig.open()
    rig.command(30e-6)
    f, _ = rig.read()
    assert f == pytest.approx(4e-6, rel=1e-9)
    assert any(line.startswith("TNS? 2") for line in sim.received)
    rig.close()


def test_one_tick_is_mov_pos_and_force_query_with_err_and_ovf_on_schedule(sim: GcsSimulator) -> None:
    rig = make(sim, error_check_every=5)
    rig.open()
    sim.received.clear()
    for k in range(10):
        rig.read()
        rig.command(20e-6 + k * 1e-7)
    assert sim.wait_until(lambda: len(sim.moves_um) == 10)  # MOV has no answer to wait for
    assert sim.received.count("POS? 1") == 10
    assert sim.received.count("TSP? 2") == 10
    assert sum(line.startswith("MOV 1 ") for line in sim.received) == 10
    assert sim.received.count("ERR?") == 2
    assert sim.received.count("OVF? 1") == 2  # the overflow state is asked with every ERR?
    assert len(sim.received) == 34
    assert sim.moves_um[-1] == pytest.approx(20.9)
    rig.close()


def test_limits_are_the_controller_travel_within_the_calibrated_travel() -> None:
    with GcsSimulator(tmn_um=5.0, tmx_um=60.0, position_um=20.0) as s:
        rig = make(s)
        rig.open()
        assert rig.limits.x_min_m == pytest.approx(5e-6)
        assert rig.limits.x_max_m == pytest.approx(60e-6)
        assert rig.controller_travel_m == pytest.approx((5e-6, 60e-6))
        rig.command(75e-6)
        assert rig.read()[1] == pytest.approx(60e-6)
        rig.close()


def test_calibrated_travel_outside_the_controller_travel_is_refused() -> None:
    with GcsSimulator(tmn_um=0.0, tmx_um=30.0, position_um=5.0) as s:
        cal = CAL.model_copy(update={"travel_min_m": 40e-6, "travel_max_m": 80e-6})
        rig = make(s, cal)
        with pytest.raises(RigError, match=r"outside the controller's travel 0\.000\.\.30\.000 um"):
            rig.open()
        with pytest.raises(RigError, match="not open"):
            rig.read()


def test_servo_is_switched_on_at_open_and_kept_on_by_default(sim: GcsSimulator) -> None:
    rig = make(sim)
    assert not sim.servo
    rig.open()
    assert sim.servo
    rig.stop()
    rig.close()
    assert sim.servo  # the controller keeps holding in closed loop


def test_stop_switches_the_servo_off_once_when_configured(sim: GcsSimulator) -> None:
    rig = make(sim, servo_off_on_stop=True)
    rig.open()
    rig.command(25e-6)
    rig.stop()
    rig.stop()
    rig.close()
    assert not sim.servo
    assert sim.received.count("SVO 1 0") == 1
    assert sim.position_um == pytest.approx(25.0)


def test_controller_error_becomes_a_rig_fault_with_its_code_and_text(sim: GcsSimulator) -> None:
    rig = make(sim, error_check_every=5)
    rig.open()
    sim.error = 73
    with pytest.raises(RigError, match=r"error 73: Motion commands are not allowed when wave generator"):
        for _ in range(5):
            rig.read()
            rig.command(30e-6)
    assert rig.fault is not None and "73" in rig.fault
    moves = len(sim.moves_um)
    rig.command(50e-6)  # a faulted rig holds
    rig.read()  # answered after anything sent before it
    assert len(sim.moves_um) == moves
    rig.rearm()  # ERR? has reset the controller's error
    rig.command(50e-6)
    assert sim.wait_until(lambda: sim.moves_um[-1] == 50.0)
    rig.close()


def test_simulator_answers_errors_as_the_gcs_reference_says(sim: GcsSimulator) -> None:
    from pipython import GCSError

    from hardware.gcs._connect import connect

    with connect(GcsSettings(host="127.0.0.1", port=sim.port)) as dev:
        with pytest.raises(GCSError) as servo_off:
            dev.MOV("1", 20.0)
        assert servo_off.value == 5
        dev.SVO("1", True)
        with pytest.raises(GCSError) as out_of_range:
            dev.MOV("1", 95.0)
        assert out_of_range.value == 7
        assert dev.qPOS("1")["1"] == pytest.approx(10.0)
        assert dev.qTMX()["1"] == pytest.approx(90.0)
        assert dev.qTSP([1, 2]) == {1: pytest.approx(10.0), 2: pytest.approx(0.05)}
        with pytest.raises(GCSError) as unknown:
            dev.send("FOO 1")
        assert unknown.value == 2


def test_missing_axis_or_force_channel_is_refused_with_the_reason(sim: GcsSimulator) -> None:
    with pytest.raises(RigError, match=r"has no axis 'A' \(it has 1\)"):
        make(sim, axis="A").open()
    with pytest.raises(RigError, match="force channel 3 does not exist.*2 input channels"):
        make(sim, force_channel=3).open()


def test_force_channel_that_drives_the_piezo_target_is_refused() -> None:
    with GcsSimulator(analog_target_channel=2) as s:
        with pytest.raises(RigError, match=r"input channel 2 \(the force sensor\) drives axis 1's target"):
            make(s).open()
        assert not s.servo


def test_error_left_from_an_earlier_session_is_cleared_not_raised(sim: GcsSimulator) -> None:
    sim.error = 10
    rig = make(sim, error_check_every=1)
    rig.open()
    assert sim.error == 0
    rig.command(30e-6)  # asks ERR? at once: must not report the old error
    assert rig.fault is None
    rig.close()


def test_link_check_measures_the_round_trip(sim: GcsSimulator) -> None:
    rig = make(sim, check_link_on_open=True, check_ticks=30, period_s=0.1, link_budget=1.0)
    rig.open()
    stats = rig.link_check
    assert stats is not None and stats.ticks == 30
    assert 0 < stats.median_s <= stats.p99_s <= stats.max_s
    assert len(sim.moves_um) >= 30  # each timed tick is a real MOV + POS? + TSP?
    again = rig.check_link(period_s=0.1, ticks=15)
    assert again.ticks == 15
    assert rig.describe()["link_check"]["ticks"] == 15
    rig.close()


def test_slow_link_is_refused_for_a_1khz_loop_with_the_measured_figure(sim: GcsSimulator) -> None:
    sim.reply_delay_s = 2e-3  # every answer 2 ms late: a tick (POS? + TSP?) takes at least 4 ms
    rig = make(sim, period_s=1e-3, check_ticks=10, check_link_on_open=True)
    with pytest.raises(RigError) as refused:
        rig.open()
    message = str(refused.value)
    assert "too slow for a 1000 Hz loop" in message
    median_ms = float(re.search(r"takes (\d+\.\d+) ms median", message).group(1))  # type: ignore[union-attr]
    assert median_ms >= 4.0
    assert "allows 0.500 ms (50% of the 1.000 ms period)" in message
    with pytest.raises(RigError, match="not open"):
        rig.read()


def test_lost_link_is_a_rig_fault_and_close_still_works(sim: GcsSimulator) -> None:
    rig = make(sim, timeout_s=0.2)
    rig.open()
    sim.drop_clients()
    with pytest.raises(RigError, match="lost the GCS controller at tcp 127.0.0.1"):
        rig.read()
    assert rig.held
    rig.close()
    rig.close()


def test_unreachable_controller_is_a_rig_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: connection refused
        rig = GcsRig(GcsSettings(host="127.0.0.1", port=port, timeout_s=0.5), CAL)
        with pytest.raises(RigError, match=f"cannot reach the GCS controller at tcp 127.0.0.1:{port}"):
            rig.open()
