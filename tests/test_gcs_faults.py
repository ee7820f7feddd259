"""GCS backend against a simulated controller that misbehaves like hardware: each link fault is a RigError, and re-arm brings the link back.

Faults are injected into the simulator (a late, merged, split, dropped or corrupted answer, an
overflow, a controller error, a controller that restarts or is gone); the backend must raise
`RigError` and nothing else, never hand out a stale answer as a reading, and come back on
re-arm wherever the simulated controller does.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from gcs_simulator import GcsSimulator
from gcs_simulator import calibration as gcs_calibration

from hardware import RigError
from hardware.gcs import GcsRig, GcsSettings

CAL = gcs_calibration("gcs fault rig")

TIMEOUT_S = 0.6
"""the client's answer timeout; generous, so that a loaded test machine does not time out by itself."""
LATE_S = 2 * TIMEOUT_S
"""how late a late answer comes: well past the timeout."""


def spring(x_um: float) -> float:
    """Force-sensor volts of a spring: 0.05 V at rest, 0.1 V per µm beyond 10 µm."""
    return 0.05 + 0.1 * max(x_um - 10.0, 0.0)


def expected_force_n(x_um: float) -> float:
    return (spring(x_um) - CAL.force_offset_v) * CAL.force_sensitivity_n_per_v


@pytest.fixture
def sim() -> Iterator[GcsSimulator]:
    with GcsSimulator(tmx_um=90.0, analog_input=spring) as s:
        yield s


@pytest.fixture
def rig(sim: GcsSimulator) -> Iterator[GcsRig]:
    r = GcsRig(GcsSettings(host="127.0.0.1", port=sim.port, check_link_on_open=False, timeout_s=TIMEOUT_S,
                           error_check_every=5), CAL)
    r.open()
    r.command(30e-6)
    yield r
    r.close()


def tick(rig: GcsRig, x_m: float) -> tuple[float, float]:
    f, x = rig.read()
    rig.command(x_m)
    return f, x


def assert_in_step(rig: GcsRig, sim: GcsSimulator) -> None:
    """The rig reads what the controller holds now, and its commands move the axis again."""
    f, x = rig.read()
    assert x == pytest.approx(sim.position_um * 1e-6, abs=1e-12)
    assert f == pytest.approx(expected_force_n(sim.position_um), rel=1e-9)
    rig.command(42e-6)
    assert rig.read()[1] == pytest.approx(42e-6, abs=1e-12)


# -- one fault each ------------------------------------------------------------------------------


def test_late_answer_is_a_timeout_fault_and_rearm_drops_it(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("late", command="POS?", delay_s=LATE_S)
    with pytest.raises(RigError, match=r"lost the GCS controller at tcp 127\.0\.0\.1:\d+ while reading: Timeout"):
        rig.read()
    assert rig.held and rig.fault is not None
    rig.rearm()  # the late answer is still on its way: dropped before the identity
    assert sim.faults_hit == ["late"]
    assert rig.last_recovery is not None and rig.last_recovery["dropped_bytes"] > 0
    assert_in_step(rig, sim)


def test_stale_answer_after_a_timeout_is_never_read_as_a_later_answer(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("late", command="POS?", delay_s=LATE_S)
    with pytest.raises(RigError, match="Timeout"):
        rig.read()
    assert sim.wait_until(lambda: sim.faults_hit == ["late"], timeout_s=10)  # the stale "1=30..." now waits in the socket
    sim.position_um = 55.0  # the controller has moved on: a stale answer would say 30 µm
    with pytest.raises(RigError, match="out of step"):
        rig.read()  # refused, not answered with the stale position
    rig.rearm()  # ERR? is not answered by the stale POS? (the old "unexpected response")
    f, x = rig.read()
    assert x == pytest.approx(55e-6, abs=1e-12)
    assert f == pytest.approx(expected_force_n(55.0), rel=1e-9)
    assert rig.last_recovery is not None and rig.last_recovery["dropped_bytes"] >= len("1=30.0000000\n")


def test_a_ticks_two_answers_merged_in_one_segment_are_read_whole(rig: GcsRig, sim: GcsSimulator) -> None:
    """One write asks POS? and TSP?; the controller sends both answers in one segment: one reading, no fault."""
    sim.inject("merged", command="POS?")  # POS?'s answer goes out only with TSP?'s, in one segment
    f, x = rig.read()
    assert sim.faults_hit == ["merged"] and rig.fault is None
    assert x == pytest.approx(30e-6, abs=1e-12) and f == pytest.approx(expected_force_n(30.0), rel=1e-9)


def test_merged_answers_across_ticks_are_a_fault_and_split_by_the_identity(sim: GcsSimulator) -> None:
    """Query by query (combined_query false): POS?'s answer held back until the next query's answer comes is
    a timeout, and re-arm's *IDN? releases it with the identity in one segment."""
    rig = GcsRig(GcsSettings(host="127.0.0.1", port=sim.port, check_link_on_open=False, timeout_s=TIMEOUT_S,
                             error_check_every=5, combined_query=False), CAL)
    rig.open()
    try:
        rig.command(30e-6)
        sim.inject("merged", command="POS?")
        with pytest.raises(RigError, match="Timeout"):
            rig.read()
        rig.rearm()  # *IDN? releases both: "1=30.0000000\n(c)… E-709 …\n" in one segment
        assert rig.last_recovery == {"reconnected": False, "dropped_bytes": len("1=30.0000000\n"), "stale_lines": 1}
        assert_in_step(rig, sim)
    finally:
        rig.close()


def test_a_late_answer_arriving_with_the_next_ticks_is_refused_not_read_as_it(rig: GcsRig, sim: GcsSimulator) -> None:
    """TSP?'s answer of one tick comes after the timeout, together with the next tick's answers: the stale
    line is an unexpected answer, never a reading, and re-arm brings the link back in step."""
    sim.inject("late", command="TSP?", delay_s=LATE_S)
    with pytest.raises(RigError, match="Timeout"):
        rig.read()
    with pytest.raises(RigError, match="out of step"):
        rig.read()
    rig.rearm()
    assert_in_step(rig, sim)


def test_split_answer_within_the_timeout_is_read_whole(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("split", command="POS?", parts=4, pause_s=0.02)
    f, x = rig.read()
    assert sim.faults_hit == ["split"]
    assert x == pytest.approx(30e-6, abs=1e-12) and f == pytest.approx(expected_force_n(30.0), rel=1e-9)
    assert rig.fault is None


def test_split_answer_slower_than_the_timeout_is_a_fault_and_rearm_reconnects(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("split", command="TSP?", parts=3, pause_s=LATE_S)
    with pytest.raises(RigError, match="while reading: Timeout"):
        rig.read()
    # The controller sends the rest of the answer before it answers *IDN?, more than a timeout later:
    # re-arm takes the link for gone and reconnects.
    rig.rearm()
    assert rig.recoveries == 1
    assert_in_step(rig, sim)
    assert sim.wait_until(lambda: sim.faults_hit == ["split"], timeout_s=10)


def test_dropped_answer_is_a_timeout_fault_and_rearm_resumes(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("drop", after_n_queries=1, command="POS?")
    tick(rig, 30e-6)
    with pytest.raises(RigError, match="Timeout"):
        tick(rig, 30e-6)
    assert sim.faults_hit == ["drop"]
    rig.rearm()
    assert rig.last_recovery == {"reconnected": False, "dropped_bytes": 0, "stale_lines": 0}
    assert_in_step(rig, sim)


def test_corrupted_answer_is_a_rig_error_not_a_reading(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("garbled", command="TSP?")  # "2=O.lOOOOOO": digits arrive as letters
    with pytest.raises(RigError, match=r"unexpected answer to 'TSP\? 2'"):
        rig.read()
    rig.rearm()
    assert_in_step(rig, sim)


def test_value_error_from_the_library_parser_is_a_rig_error(sim: GcsSimulator) -> None:
    sim.inject("garbled", command="TSC?")  # pipython reads TSC? with int(): ValueError
    rig = GcsRig(GcsSettings(host="127.0.0.1", port=sim.port, check_link_on_open=False, timeout_s=TIMEOUT_S), CAL)
    with pytest.raises(RigError, match=r"refused the setup: ValueError: invalid literal for int\(\)"):
        rig.open()
    with pytest.raises(RigError, match="not open"):
        rig.read()
    rig.open()  # the controller answers properly again: a fresh open works
    assert rig.read()[1] == pytest.approx(10e-6, abs=1e-12)
    rig.close()


def test_overflow_is_a_fault_and_rearm_waits_until_the_axis_is_back_in_range(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("ovf")
    with pytest.raises(RigError, match=r"axis 1 of the GCS controller is in overflow \(OVF\? 1 = 1\)"):
        for _ in range(5):  # OVF? is asked with ERR?, every 5 ticks here
            tick(rig, 31e-6)
    with pytest.raises(RigError, match="in overflow"):
        rig.rearm()  # the controller still reports it
    assert rig.held
    sim.clear("ovf")
    rig.rearm()
    assert_in_step(rig, sim)


def test_controller_error_is_a_fault_and_rearm_clears_it(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("err", after_n_queries=2, code=10)
    with pytest.raises(RigError, match=r"GCS controller reports error 10: Controller was stopped by command"):
        for _ in range(5):
            tick(rig, 31e-6)
    rig.rearm()  # ERR? has read (and so reset) the error
    assert_in_step(rig, sim)


def test_persisting_controller_error_keeps_rearm_refused_until_it_clears(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.inject("err", code=73, sticky=True)
    with pytest.raises(RigError, match="error 73"):
        for _ in range(5):
            tick(rig, 31e-6)
    with pytest.raises(RigError, match="still reports error 73"):
        rig.rearm()
    sim.clear("err")
    rig.rearm()
    assert_in_step(rig, sim)


# -- a link that goes away ------------------------------------------------------------------------


def test_controller_that_restarts_is_reconnected_by_rearm(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.drop_clients()  # power cycle: the connection closes, the controller listens again
    # closed or reset: found by the read (ConnectionError) or by the tick's one write of its queries (BrokenPipeError)
    with pytest.raises(RigError, match=r"while reading: (Connection\w*|BrokenPipe)Error"):
        rig.read()
    sim.position_um = 25.0
    rig.rearm()
    assert rig.reconnects == 1 and rig.last_recovery is not None and rig.last_recovery["reconnected"]
    assert_in_step(rig, sim)


def test_open_after_a_lost_link_reconnects(rig: GcsRig, sim: GcsSimulator) -> None:
    sim.drop_clients()
    with pytest.raises(RigError):
        rig.read()
    rig.open()
    assert rig.reconnects == 1 and not rig.held
    assert_in_step(rig, sim)


def test_controller_gone_refuses_rearm_with_the_reason_and_comes_back_when_it_does(rig: GcsRig, sim: GcsSimulator) -> None:
    port = sim.port
    sim.stop()
    with pytest.raises(RigError, match="lost the GCS controller"):
        rig.read()
    with pytest.raises(RigError, match=rf"cannot recover the GCS controller at tcp 127\.0\.0\.1:{port} \(.*\): cannot reach"):
        rig.rearm()
    with pytest.raises(RigError):
        rig.read()
    assert rig.held
    back = GcsSimulator(tmx_um=90.0, analog_input=spring, position_um=20.0)
    back.start(port)  # the same controller answers at the same address again
    try:
        rig.rearm()
        assert rig.reconnects == 1
        assert_in_step(rig, back)
    finally:
        back.stop()


def test_a_different_controller_at_the_address_is_refused(rig: GcsRig, sim: GcsSimulator) -> None:
    port = sim.port
    sim.stop()
    with pytest.raises(RigError):
        rig.read()
    other = GcsSimulator(tmx_um=90.0, analog_input=spring,
                         idn="(c)2024 Physik Instrumente (PI) GmbH & Co. KG, E-709.CRG, 9999999999, 01.240")
    other.start(port)
    try:
        with pytest.raises(RigError, match=r"a different controller answers at tcp 127\.0\.0\.1:\d+: .*9999999999"):
            rig.rearm()
    finally:
        other.stop()
    assert rig.held


def test_loop_contract_recover_then_rearm_then_one_tick(rig: GcsRig, sim: GcsSimulator) -> None:
    """What the console's loop does after a rig fault: recover(), rearm(), then one read and command."""
    sim.inject("late", command="TSP?", delay_s=LATE_S)
    with pytest.raises(RigError):
        rig.read()
    rig.recover()
    assert rig.held  # recover() alone lets no command through
    moves = len(sim.moves_um)
    rig.command(50e-6)
    assert len(sim.moves_um) == moves
    rig.rearm()
    f, x = rig.read()
    rig.command(x)
    assert x == pytest.approx(30e-6, abs=1e-12)
    assert rig.recoveries == 1 and rig.describe()["recoveries"] == 1
