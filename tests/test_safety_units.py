"""Limit checks and rupture detection, tick by tick, on hand-made sequences."""

from __future__ import annotations

import math

from controller.safety import (
    FORCE_LIMIT, OK, POSITION_RANGE, SENSOR_NAN, SENSOR_RANGE, SENSOR_STUCK, STRAIN_LIMIT, TRAVEL_LIMIT,
    LimitMonitor, RuptureDetector, SafetyLimits,
)

LIM = SafetyLimits(force_max_n=2e-6, x_min_m=0.0, x_max_m=100e-6, strain_max=0.3, sensor_range_n=20e-6,
                   slew_max_m_per_s=1e-3, stuck_ticks=5)


def _monitor() -> LimitMonitor:
    return LimitMonitor(LIM, 1e-3)


def test_readings_inside_the_limits_pass() -> None:
    m = _monitor()
    for i in range(100):
        assert m.check_reading(1e-6 + i * 1e-10, 20e-6 + i * 1e-10, 0.1) == OK


def test_each_limit_has_its_code() -> None:
    assert _monitor().check_reading(2.1e-6, 20e-6, 0.0) == FORCE_LIMIT
    assert _monitor().check_reading(-2.1e-6, 20e-6, 0.0) == FORCE_LIMIT
    assert _monitor().check_reading(1e-6, 20e-6, 0.31) == STRAIN_LIMIT
    assert _monitor().check_reading(math.nan, 20e-6, 0.0) == SENSOR_NAN
    assert _monitor().check_reading(1e-6, math.nan, 0.0) == SENSOR_NAN
    assert _monitor().check_reading(25e-6, 20e-6, 0.0) == SENSOR_RANGE
    assert _monitor().check_reading(1e-6, 102e-6, 0.0) == POSITION_RANGE


def test_a_stuck_sensor_is_caught_after_the_set_count_and_noise_resets_it() -> None:
    m = _monitor()
    codes = [m.check_reading(1e-6, 20e-6, 0.0) for _ in range(6)]
    assert codes[:5] == [OK] * 5 and codes[5] == SENSOR_STUCK
    m = _monitor()
    codes = [m.check_reading(1e-6 + (i % 2) * 1e-12, 20e-6, 0.0) for i in range(50)]
    assert set(codes) == {OK}


def test_slew_limit_and_travel_ends() -> None:
    m = _monitor()
    assert m.limit_command(30e-6, 20e-6) == 20e-6 + 1e-6  # 1 mm/s × 1 ms
    assert m.limit_command(10e-6, 20e-6) == 20e-6 - 1e-6
    assert m.limit_command(20.5e-6, 20e-6) == 20.5e-6
    assert m.check_command(100e-6) == TRAVEL_LIMIT
    assert m.check_command(0.0) == TRAVEL_LIMIT
    assert m.check_command(50e-6) == OK


def test_rupture_is_a_drop_the_command_did_not_ask_for() -> None:
    d = RuptureDetector()
    forces = [1e-6] * 20 + [0.0]
    flags = [d.update(f, 1e-6, None) for f in forces]
    assert flags == [False] * 20 + [True]


def test_unloading_on_purpose_is_not_a_rupture() -> None:
    d = RuptureDetector()
    flags = [d.update(f, f, None) for f in [1e-6] * 20 + [0.0] * 5]
    assert not any(flags)


def test_a_force_falling_toward_a_lower_command_is_not_a_rupture() -> None:
    """A test that starts above its preload (the rig left at 1.2 µN, the protocol at 0.1 µN) unloads fast to it."""
    d = RuptureDetector()
    flags = [d.update(f, 0.1e-6, None) for f in [1.2e-6] * 10 + [0.9e-6, 0.6e-6, 0.4e-6, 0.25e-6, 0.15e-6, 0.1e-6] * 1]
    assert not any(flags)
    # Not even when the loop undershoots far below the preload on the way (the MEC does): until the force has
    # reached the first setpoint and held it, the detector is not armed.
    d = RuptureDetector()
    flags = [d.update(f, 0.6e-6, None) for f in [1.2e-6] * 10 + [0.9e-6, 0.6e-6, 0.05e-6, 0.02e-6]]
    assert not any(flags) and not d.armed
    # Once it has held the command for arm_ticks, the same fall through and far below it is the fibril letting go.
    flags = [d.update(f, 0.6e-6, None) for f in [0.6e-6] * d.arm_ticks + [1.2e-6] * 5 + [0.9e-6, 0.6e-6, 0.05e-6]]
    assert d.armed and flags[-1] is True and not any(flags[:-1])


def test_the_detector_arms_only_once_the_force_has_held_the_first_setpoint() -> None:
    d = RuptureDetector(arm_ticks=20)
    for _ in range(19):
        d.update(0.3e-6, 0.3e-6, None)
    assert not d.armed
    d.update(0.5e-6, 0.3e-6, None)  # 0.2 µN above the command: the count starts again
    for _ in range(19):
        d.update(0.3e-6, 0.3e-6, None)
    assert not d.armed
    d.update(0.3e-6, 0.3e-6, None)
    assert d.armed
    # A slack fibril being loaded (the force below the command) arms it too, so a break on the way is caught.
    d = RuptureDetector(arm_ticks=20)
    for k in range(20):
        d.update(k * 1e-9, 0.3e-6, None)
    assert d.armed


def test_slow_force_changes_and_noise_are_not_ruptures() -> None:
    d = RuptureDetector()
    # A 10 Hz sine of 0.4 µN amplitude about 1 µN, commanded and followed.
    f = [1e-6 + 0.4e-6 * math.sin(2 * math.pi * 10 * k * 1e-3) for k in range(2000)]
    assert not any(d.update(v, v, None) for v in f)
    d = RuptureDetector()
    assert not any(d.update(0.3e-6 + (3e-9 if k % 3 else -3e-9), 0.3e-6, None) for k in range(2000))


def test_with_the_mec_the_residual_must_jump_too() -> None:
    d = RuptureDetector()
    for _ in range(30):
        d.update(1e-6, 1e-6, 0.0)
    # Force vanishes but the model's residual did not move: a sensor glitch, not a rupture.
    assert d.update(0.0, 1e-6, 0.0) is False
    d = RuptureDetector()
    for _ in range(30):
        d.update(1e-6, 1e-6, 0.0)
    assert d.update(0.0, 1e-6, 1e-6) is True
