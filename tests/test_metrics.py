"""Step metrics (controller/metrics.py) against hand-checked responses.

The primary figures are the raw force against the command; `smoothed` is the paper's
moving-average variant relative to the response's own final value.
"""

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
    sm = m.smoothed
    assert tau * math.log(50) - 1e-4 <= sm.settling_time_2pct_s <= tau * math.log(50) + TS + 1e-4  # type: ignore[operator]
    assert tau * math.log(20) - 1e-4 <= sm.settling_time_5pct_s <= tau * math.log(20) + TS + 1e-4  # type: ignore[operator]
    # Raw, against the command: no noise, so the band is 5 % of the step and one tick outside counts.
    assert m.noise_std_n == 0.0 and m.settling_band_n == pytest.approx(0.05 * dy, rel=1e-12)
    assert tau * math.log(20) <= m.settling_time_s <= tau * math.log(20) + TS + 1e-9  # type: ignore[operator]
    assert m.overshoot_n == 0.0 and m.overshoot_pct == 0.0
    assert sm.overshoot_n == pytest.approx(0.0, abs=1e-12 * dy)
    assert sm.overshoot_pct == pytest.approx(0.0, abs=1e-9)
    assert sm.window_s == 0.011  # 11 ticks of 1 ms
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
    # It settles on the command, so the raw peak over the command is the classic overshoot (sampled at 1 kHz).
    assert m.overshoot_pct == pytest.approx(100 * expected, rel=1e-3)
    assert m.overshoot_n == pytest.approx(dy * expected, rel=1e-3)
    assert m.smoothed.overshoot_pct == pytest.approx(100 * expected, rel=2e-3)
    assert m.smoothed.overshoot_n == pytest.approx(dy * expected, rel=2e-3)
    assert m.smoothed.overshoot_n < m.overshoot_n  # the moving average shaves the peak
    # Settling against an independent scan of the closed form on a 1 µs grid.
    fine = np.arange(0, 4.0, 1e-6)
    last_out = fine[np.nonzero(np.abs(y(fine) - 1) > 0.02)[0][-1]]
    assert m.smoothed.settling_time_2pct_s == pytest.approx(last_out, abs=2 * TS)
    last_out_5 = fine[np.nonzero(np.abs(y(fine) - 1) > 0.05)[0][-1]]
    assert last_out_5 <= m.settling_time_s <= last_out_5 + TS + 1e-9  # type: ignore[operator]


def test_downward_step_is_measured_from_the_preload() -> None:
    tau, pre, dy = 0.05, 1.0e-6, -0.4e-6
    t, r = _record(preload=pre, step=dy)
    f = np.where(t >= T_STEP, pre + dy * (1 - np.exp(-(t - T_STEP) / tau)), pre)
    m = step_metrics(t, f, r, T_STEP)
    assert m.step_n == pytest.approx(dy)
    assert m.rise_time_s == pytest.approx(tau * math.log(9), abs=3e-4)
    assert m.time_to_90pct_s == pytest.approx(tau * math.log(10), abs=3e-4)
    assert m.overshoot_n == pytest.approx(0.0, abs=1e-12 * abs(dy))
    assert m.smoothed.overshoot_n == pytest.approx(0.0, abs=1e-12 * abs(dy))
    assert tau * math.log(20) <= m.settling_time_s <= tau * math.log(20) + TS + 1e-9  # type: ignore[operator]


def test_steady_state_error_is_command_minus_final_response() -> None:
    tau, dy = 0.05, 0.5e-6
    t, r = _record(step=dy, preload=0.0)
    f = np.where(t >= T_STEP, 0.9 * dy * (1 - np.exp(-(t - T_STEP) / tau)), 0.0)
    m = step_metrics(t, f, r, T_STEP)
    assert m.steady_state_error_n == pytest.approx(0.1 * dy, rel=1e-9)
    assert m.y_final_n == pytest.approx(0.9 * dy, rel=1e-9)
    # 10 % short of the command never enters the 5 % band around it; around its own final value it settles.
    assert m.settling_time_s is None
    assert m.smoothed.settling_time_5pct_s is not None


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
    assert m.smoothed.window_s == TS  # no smoothing: a window of one tick
    assert m.transient.mean_abs_error_n == pytest.approx(a, rel=1e-9)
    assert m.transient.variance_n2 == pytest.approx(a * a, rel=1e-9)
    assert m.steady.mean_abs_error_n == pytest.approx(b, rel=1e-9)
    assert m.steady.variance_n2 == pytest.approx(b * b, rel=1e-9)
    assert np.count_nonzero(transient) == 500 and np.count_nonzero(steady) == 500
    assert m.iae_n_s == pytest.approx((500 * a + 500 * b) * TS, rel=1e-9)


def test_a_response_that_never_settles_has_no_settling_time() -> None:
    """A ±30 % oscillation: it passes through the band in its last ticks, but it never settled."""
    dy = 0.5e-6
    t, r = _record(step=dy, preload=0.0)
    f = np.where(t >= T_STEP, dy * (1 + 0.3 * np.sin(2 * math.pi * 3 * (t - T_STEP))), 0.0)
    m = step_metrics(t, f, r, T_STEP)
    assert abs(f[-1] - r[-1]) < m.settling_band_n  # inside at the very last tick
    assert m.settling_time_s is None
    assert m.smoothed.settling_time_2pct_s is None and m.smoothed.settling_time_5pct_s is None


def test_a_flat_response_has_no_rise_or_overshoot() -> None:
    t, r = _record()
    f = np.full_like(t, 0.3e-6)
    m = step_metrics(t, f, r, T_STEP)
    assert m.rise_time_s is None and m.smoothed.overshoot_n is None and m.smoothed.settling_time_2pct_s is None
    # Against the command: it never goes beyond it, and never gets near it.
    assert m.overshoot_n == 0.0 and m.overshoot_pct == 0.0 and m.settling_time_s is None
    assert m.steady_state_error_n == pytest.approx(0.5e-6)


def test_no_commanded_step_has_no_overshoot() -> None:
    t = np.arange(3000) * TS
    r = np.full_like(t, 0.3e-6)
    f = r + 1e-9 * np.sin(t)
    m = step_metrics(t, f, r, T_STEP)
    assert m.step_n == 0.0 and m.overshoot_n is None and m.overshoot_pct is None


def test_record_needs_samples_around_the_step() -> None:
    t, r = _record()
    with pytest.raises(ValueError):
        step_metrics(t, r, r, 0.0)
    with pytest.raises(ValueError):
        step_metrics(t, r[:-1], r, T_STEP)


# -- the raw figures against the command ----------------------------------------------------------


def _first_order(tau: float, pre: float, dy: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, r = _record(preload=pre, step=dy)
    f = np.where(t >= T_STEP, pre + dy * (1 - np.exp(-(t - T_STEP) / tau)), pre)
    return t, f, r


def test_a_three_tick_spike_above_the_command_is_the_overshoot() -> None:
    """First order (never above the command) plus 3 ticks at h above it: the raw overshoot is h, the 11-tick average ≈ 3h/11."""
    tau, pre, dy, h = 0.05, 0.3e-6, 0.5e-6, 40e-9
    t, f, r = _first_order(tau, pre, dy)
    k0 = int(round((T_STEP + 0.3) / TS))  # 6 τ after the step: 1.2 nN below the command
    f[k0:k0 + 3] = pre + dy + h
    m = step_metrics(t, f, r, T_STEP)
    assert m.overshoot_n == pytest.approx(h, rel=1e-9)
    assert m.overshoot_pct == pytest.approx(100 * h / dy, rel=1e-9)
    assert m.smoothed.overshoot_n is not None and m.smoothed.overshoot_n < 0.3 * h
    # 3 ticks at h and 8 neighbours within 1.3 nN below the command, over 11.
    assert m.smoothed.overshoot_n == pytest.approx(3 * h / 11, abs=1e-9)
    # The spike leaves the 5 % band (25 nN) too: the response settles after it, at 0.303 s.
    assert m.settling_band_n == pytest.approx(0.05 * dy, rel=1e-12)
    assert m.settling_time_s == pytest.approx(0.303, abs=1e-9)
    # ... which the smoothed 5 % figure does not see (the spike averages to ≈ 11 nN < 25 nN).
    assert m.smoothed.settling_time_5pct_s == pytest.approx(tau * math.log(20), abs=TS + 1e-4)


def test_an_exponential_approach_settles_at_tau_ln_20() -> None:
    """f − r = −Δr·exp(−t/τ) and no noise: inside 5 % of Δr from t = τ ln 20, within one tick."""
    tau, pre, dy = 0.1, 0.2e-6, 0.5e-6
    t, f, r = _first_order(tau, pre, dy)
    m = step_metrics(t, f, r, T_STEP)
    assert m.noise_std_n == 0.0
    assert tau * math.log(20) <= m.settling_time_s <= tau * math.log(20) + TS + 1e-9  # type: ignore[operator]


def test_a_response_that_never_enters_the_band_has_no_settling_time() -> None:
    """Settling 7 % short of the command stays outside the 5 % band to the end."""
    tau, dy = 0.05, 0.5e-6
    t, r = _record(step=dy, preload=0.0)
    f = np.where(t >= T_STEP, 0.93 * dy * (1 - np.exp(-(t - T_STEP) / tau)), 0.0)
    m = step_metrics(t, f, r, T_STEP)
    assert m.settling_time_s is None
    assert m.overshoot_n == 0.0


def test_white_noise_sets_the_band_but_does_not_keep_a_step_from_settling() -> None:
    """A perfect step plus seeded white noise of σ = 20 nN: σ estimated within 10 %, band 3σ > 5 % of 0.5 µN."""
    sigma, pre, dy = 20e-9, 0.3e-6, 0.5e-6
    t, r = _record(preload=pre, step=dy, post_s=3.0)
    f = r + np.random.default_rng(7).normal(0.0, sigma, t.size)
    m = step_metrics(t, f, r, T_STEP, pre_window_s=1.0)
    assert m.noise_std_n == pytest.approx(sigma, rel=0.1)
    assert 3 * m.noise_std_n > 0.05 * dy
    assert m.settling_band_n == pytest.approx(3 * m.noise_std_n, rel=1e-12)
    assert m.settling_time_s is not None and m.settling_time_s < 0.01
    # Single ticks beyond 3σ do happen over 3000 ticks; they are not excursions.
    assert np.count_nonzero(np.abs(f - r)[t >= T_STEP] > m.settling_band_n) >= 1
    # A given σ is used as it is.
    given = step_metrics(t, f, r, T_STEP, noise_std_n=sigma)
    assert given.noise_std_n == sigma and given.settling_band_n == pytest.approx(3 * sigma, rel=1e-12)
    # The estimate is robust to a slow drift before the step (a ramp adds a constant to diff(f)).
    drift = np.where(t < T_STEP, 50e-9 * t, 0.0)
    assert step_metrics(t, f + drift, r, T_STEP, pre_window_s=1.0).noise_std_n == pytest.approx(m.noise_std_n, rel=1e-6)


def test_one_tick_outside_counts_only_without_noise() -> None:
    """A perfect step with a glitch of 2× the band at 0.5 s: one tick counts when σ = 0, two ticks when σ > 0."""
    pre, dy = 0.3e-6, 0.5e-6
    t, r = _record(preload=pre, step=dy)
    k = int(round((T_STEP + 0.5) / TS))
    one = r.copy()
    one[k] += 50e-9
    two = one.copy()
    two[k + 1] += 50e-9
    assert step_metrics(t, one, r, T_STEP).settling_time_s == pytest.approx(0.501, abs=1e-9)  # σ estimated 0
    assert step_metrics(t, one, r, T_STEP, noise_std_n=1e-9).settling_time_s == 0.0
    assert step_metrics(t, two, r, T_STEP, noise_std_n=1e-9).settling_time_s == pytest.approx(0.502, abs=1e-9)
    with pytest.raises(ValueError):
        step_metrics(t, one, r, T_STEP, noise_std_n=-1e-9)


def test_a_negative_step_mirrors_a_positive_one() -> None:
    """Mirror a noisy first order with a spike about the preload: the same figures, the signed ones negated."""
    tau, pre, dy, h = 0.05, 1.0e-6, 0.5e-6, 40e-9
    t, f, r = _first_order(tau, pre, dy)
    k0 = int(round((T_STEP + 0.3) / TS))
    f[k0:k0 + 3] = pre + dy + h
    f = f + np.random.default_rng(3).normal(0.0, 3e-9, t.size)
    up = step_metrics(t, f, r, T_STEP)
    down = step_metrics(t, 2 * pre - f, 2 * pre - r, T_STEP)
    assert down.step_n == pytest.approx(-up.step_n, rel=1e-9)
    assert down.steady_state_error_n == pytest.approx(-up.steady_state_error_n, rel=1e-6)
    assert down.overshoot_n == pytest.approx(up.overshoot_n, rel=1e-6)
    assert down.overshoot_pct == pytest.approx(up.overshoot_pct, rel=1e-6)
    assert up.overshoot_n == pytest.approx(h, abs=4 * 3e-9)  # the spike, give or take the noise on it
    assert down.noise_std_n == pytest.approx(up.noise_std_n, rel=1e-9)
    assert down.settling_band_n == pytest.approx(up.settling_band_n, rel=1e-9)
    assert down.settling_time_s == up.settling_time_s == pytest.approx(0.303, abs=1e-9)
    assert down.rise_time_s == pytest.approx(up.rise_time_s, rel=1e-6)  # type: ignore[arg-type]
    assert down.smoothed.overshoot_n == pytest.approx(up.smoothed.overshoot_n, rel=1e-6)  # type: ignore[arg-type]
    assert down.smoothed.settling_time_2pct_s == up.smoothed.settling_time_2pct_s
