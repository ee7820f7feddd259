"""The rig operations' state machines (app/loop/ops.py) on synthetic readings: the tare's rest criterion with its
numbers, the move's travel clamp and force bound, the unload's convergence on a spring."""

from __future__ import annotations

import numpy as np
import pytest

from app.loop.messages import Move, Tare, Unload
from app.loop.ops import MoveOp, TareOp, UnloadOp

TARE = Tare(n_ticks=500, max_std_n=10e-9, max_drift_n=3e-9, max_offset_n=0.1e-6)


def _tare(readings: np.ndarray, offset: float = 0.0) -> TareOp:
    op = TareOp(TARE, offset)
    for f in readings:
        assert not op.done
        op.tick(float(f), 0.0, 0.0)
    assert op.done
    return op


def test_tare_takes_the_mean_of_a_signal_at_rest_and_refuses_one_that_is_not() -> None:
    rng = np.random.default_rng(1)
    quiet = 12e-9 + 3e-9 * rng.standard_normal(500)
    op = _tare(quiet, offset=1e-9)
    assert op.status == "done"
    assert op.result["offset_n"] == pytest.approx(1e-9 + quiet.mean(), abs=1e-15)
    assert op.result["std_n"] == pytest.approx(quiet.std(ddof=1), rel=1e-9)

    noisy = 30e-9 * rng.standard_normal(500)
    op = _tare(noisy)
    assert op.status == "refused" and "standard deviation" in (op.reason or "") and "0.0100 µN" in (op.reason or "")

    drifting = np.linspace(0.0, 10e-9, 500) + 1e-9 * rng.standard_normal(500)  # 5 nN between the halves
    op = _tare(drifting)
    assert op.status == "refused" and "drifted" in (op.reason or "") and "0.0030 µN" in (op.reason or "")

    loaded = 0.4e-6 + 3e-9 * rng.standard_normal(500)
    op = _tare(loaded)
    assert op.status == "refused" and "looks loaded" in (op.reason or "")


def test_a_move_clamps_to_the_travel_and_stops_at_the_force_bound() -> None:
    op = MoveOp(Move("jog", 150e-6, 10e-6, 1e-6), 1e-3, 0.0, 100e-6, 99.99e-6)
    x = 99.99e-6
    while not op.done:
        x = op.tick(0.0, x, x)
    assert x == 100e-6 and op.result["clamped"] is True and "travel limit" in (op.reason or "")
    op = MoveOp(Move("jog", 50e-6, 10e-6, 1e-6), 1e-3, 0.0, 100e-6, 10e-6)
    x = 10e-6
    for _ in range(3):
        x = op.tick(0.0, x, x)
    assert x == pytest.approx(10.03e-6)  # 10 nm a tick at 10 µm/s
    assert op.tick(1.5e-6, x, x) == x and op.status == "limit"


def test_unload_brings_a_loaded_spring_to_zero_at_the_bounded_rate_without_overshoot() -> None:
    k, x_slack, period = 0.2, 10e-6, 1e-3  # a fibril of 0.2 N/m (force only in tension)
    x = x_slack + 0.5e-6 / k
    cmd = Unload(target_n=0.0, rate_n_per_s=1e-6, gain_m_per_n=0.5 / k, speed_m_per_s=10e-6, tolerance_n=5e-9,
                 settle_ticks=200, timeout_ticks=60_000, force_max_n=20e-6)
    op = UnloadOp(cmd, period, 0.5e-6)
    forces = []
    while not op.done:
        f = max(0.0, k * (x - x_slack))
        forces.append(f)
        x = op.tick(f, x, x)
    assert op.status == "done" and abs(op.result["force_n"]) <= 5e-9
    assert np.max(np.abs(np.diff(forces))) <= 1e-6 * period * 1.01  # the force follows the bounded setpoint
    assert len(forces) < 2000
