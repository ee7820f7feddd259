"""Step metrics (controller/metrics.py) against hand-checked responses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import step_metrics

TS = 1e-3
T_STEP = 1.0


def _record(y_after: np.ndarray | None = None, *, preload: float = 0.3e-6, step: float = 0.5e-6, post_s: float = 3.0):  # type: ignore[no-untyped-def]
    """t, command and a response that is `preload + step·y_after(t − T_STEP)` after the step."""
    t = np.arange(int(round((T_STEP + post_s) / TS))) * TS
    r = np.where(t >= T_STEP, preload + step, preload)
    return t, r


def test_first_order_response() -> None:
    """y = 1 − exp(−t/τ): rise 10–90 % = τ ln 9, settling 2 % = τ ln 50, 5 % = τ ln 20, no overshoot."""
    tau, pre, dy = 0.1, 0.3e-6, 0.5e-6
    t, r = _record(preload=pre, step=dy)
    f = np.where(t >= T_STEP, pre + dy * (1 - np.exp(-(t - T_STEP) / tau)), pre)
    m = step_metrics(t, f, r, T_STEP)
    assert m.y_init_n == pytest.approx(pre, rel=1e-12)  # measured from the preload, not from zero
    assert m.step_n == pytest.approx(dy, rel=1e-12)
    assert m.rise_time_s == pytest.approx(tau * math.log(9), abs=3e-4)
    assert m.time_to_90pct_s == pytest.approx(tau * math.log(10), abs=3e-4)
    # Settling is the first tick inside the band for good: up to one period late.
    assert tau * math.log(50) - 1e-4 <= m.settling_time_2pct_s <= tau * math.log(50) + TS + 1e-4  # type: ignore[operator]
    assert tau * math.log(20) - 1e-4 <= m.settling_time_5pct_s <= tau * math.log(20) + TS + 1e-4  # type: ignore[operator]
    assert m.overshoot_n == pytest.approx(0.0, abs=1e-12 * dy)
    assert m.overshoot_pct == pytest.approx(0.0, abs=1e-9)
    assert m.steady_state_error_n == pytest.approx(0.0, abs=1e-9 * dy)
    # IAE of dy·exp(−t/τ) from the step: dy·τ (discretely, a right-endpoint sum with the first sample at 0).
    assert m.iae_n_s == pytest.approx(dy * TS / (1 - math.exp(-TS / tau)), rel=1e-6)


def test_second_order_underdamped_overshoot() -> None:
    """y = 1 − e^{−ζωt}(cos ω_d t + ζ/√(1−ζ²) sin ω_d t): overshoot exp(−πζ/√(1−ζ²))."""
    zeta, wn, dy = 0.3, 10.0, 0.5e-6
    wd = wn * math.sqrt(1 - zeta**2)

    def y(s: np.ndarray) -> np.ndarray:
        return 1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * s))

    t, r = _record(step=dy, preload=0.0, post_s=4.0)
    f = np.where(t >= T_STEP, dy * y(np.maximum(t - T_STEP, 0)), 0.0)
    m = step_metrics(t, f, r, T_STEP)
    expected = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(100 * expected, rel=2e-3)
    assert m.overshoot_n == pytest.approx(dy * expected, rel=2e-3)
    # Settling against an independent scan of the closed form on a 1 µs grid.
    fine = np.arange(0, 4.0, 1e-6)
    last_out = fine[np.nonzero(np.abs(y(fine) - 1) > 0.02)[0][-1]]
    assert m.settling_time_2pct_s == pytest.approx(last_out, abs=2 * TS)


def test_downward_step_is_measured_from_the_preload() -> None:
    tau, pre, dy = 0.05, 1.0e-6, -0.4e-6
    t, r = _record(preload=pre, step=dy)
    f = np.where(t >= T_STEP, pre + dy * (1 - np.exp(-(t - T_STEP) / tau)), pre)
    m = step_metrics(t, f, r, T_STEP)
    assert m.step_n == pytest.approx(dy)
    assert m.rise_time_s == pytest.approx(tau * math.log(9), abs=3e-4)
    assert m.time_to_90pct_s == pytest.approx(tau * math.log(10), abs=3e-4)
    assert m.overshoot_n == pytest.approx(0.0, abs=1e-12 * abs(dy))


def test_steady_state_error_is_command_minus_final_response() -> None:
    tau, dy = 0.05, 0.5e-6
    t, r = _record(step=dy, preload=0.0)
    f = np.where(t >= T_STEP, 0.9 * dy * (1 - np.exp(-(t - T_STEP) / tau)), 0.0)
    m = step_metrics(t, f, r, T_STEP)
    assert m.steady_state_error_n == pytest.approx(0.1 * dy, rel=1e-9)
    assert m.y_final_n == pytest.approx(0.9 * dy, rel=1e-9)


def test_window_errors_and_iae() -> None:
    """Transient window [t_step, t_step + 0.5 s), steady window the last 0.5 s: mean |e| and variance."""
    dy, a, b = 0.5e-6, 4e-9, 1e-9
    t, r = _record(step=dy, preload=0.0, post_s=2.0)
    k = np.arange(t.size)
    f = r.copy()
    after = t >= T_STEP
    transient = after & (t < T_STEP + 0.5)
    steady = t >= t[-1] - 0.5 + TS / 2
    f[transient] += a * (-1.0) ** k[transient]  # e = ∓a, mean 0
    f[steady] += b + b * (-1.0) ** k[steady]  # e ∈ {0, −2b}
    m = step_metrics(t, f, r, T_STEP, smooth_s=0.0)
    assert m.transient.mean_abs_error_n == pytest.approx(a, rel=1e-9)
    assert m.transient.variance_n2 == pytest.approx(a * a, rel=1e-9)
    assert m.steady.mean_abs_error_n == pytest.approx(b, rel=1e-9)
    assert m.steady.variance_n2 == pytest.approx(b * b, rel=1e-9)
    assert np.count_nonzero(transient) == 500 and np.count_nonzero(steady) == 500
    assert m.iae_n_s == pytest.approx((500 * a + 500 * b) * TS, rel=1e-9)


def test_a_response_that_never_settles_has_no_settling_time() -> None:
    dy = 0.5e-6
    t, r = _record(step=dy, preload=0.0)
    f = np.where(t >= T_STEP, dy * (1 + 0.3 * np.sin(2 * math.pi * 3 * (t - T_STEP))), 0.0)
    m = step_metrics(t, f, r, T_STEP)
    assert m.settling_time_2pct_s is None and m.settling_time_5pct_s is None


def test_a_flat_response_has_no_rise_or_overshoot() -> None:
    t, r = _record()
    f = np.full_like(t, 0.3e-6)
    m = step_metrics(t, f, r, T_STEP)
    assert m.rise_time_s is None and m.overshoot_n is None and m.settling_time_2pct_s is None
    assert m.steady_state_error_n == pytest.approx(0.5e-6)


def test_record_needs_samples_around_the_step() -> None:
    t, r = _record()
    with pytest.raises(ValueError):
        step_metrics(t, r, r, 0.0)
    with pytest.raises(ValueError):
        step_metrics(t, r[:-1], r, T_STEP)
