"""A fresh InvOLS from a contact ramp against a rigid stop: synthetic ramps of known InvOLS plus noise, the
reported uncertainty against the scatter of repeated fits, and the ramps it must refuse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.invols import MIN_R_SQUARED, InvolsFitError, fit_invols

INVOLS = 400e-9  # m/V: K_c 5 N/m and 2 uN/V
CONTACT = 1.2e-6


def ramp(rng: np.random.Generator, noise_v: float = 5e-3, n: int = 600, invols: float = INVOLS,
         contact: float = CONTACT, offset_v: float = 0.1, curvature: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """x_p from 0 to 3 um; the lever free below `contact`, pressed on the stop above it."""
    x = np.linspace(0.0, 3e-6, n)
    d = np.clip(x - contact, 0.0, None)
    v = offset_v + d / invols * (1.0 + curvature * d / (x[-1] - contact)) + rng.normal(0.0, noise_v, n)
    return x, v


def test_the_fit_recovers_a_known_invols_and_contact_point() -> None:
    rng = np.random.default_rng(7)
    x, v = ramp(rng)
    fit = fit_invols(x, v)
    assert fit.invols_m_per_v == pytest.approx(INVOLS, rel=3 * fit.relative_uncertainty)
    assert fit.relative_uncertainty < 1e-3
    assert fit.contact_position_m == pytest.approx(CONTACT, abs=0.05e-6)
    assert fit.free_level_v == pytest.approx(0.1, abs=0.01)
    assert fit.r_squared > MIN_R_SQUARED and fit.total_points == 600
    assert 0.9 * 300 < fit.contact_points < 360


@pytest.mark.parametrize("flip_x, flip_v", [(True, False), (False, True), (True, True)])
def test_either_direction_and_polarity_and_unsorted_input(flip_x: bool, flip_v: bool) -> None:
    rng = np.random.default_rng(11)
    x, v = ramp(rng)
    if flip_x:  # contact at the low end of x_p
        x = x[-1] - x
    if flip_v:
        v = -v
    order = rng.permutation(x.size)
    fit = fit_invols(x[order], v[order])
    sign = (-1 if flip_x else 1) * (-1 if flip_v else 1)
    assert fit.invols_m_per_v == pytest.approx(sign * INVOLS, rel=5 * fit.relative_uncertainty)


def test_reported_uncertainty_matches_the_scatter_of_repeated_noisy_fits() -> None:
    rng = np.random.default_rng(2026)
    est, reported = [], []
    for _ in range(200):
        fit = fit_invols(*ramp(rng, noise_v=20e-3))
        est.append(fit.invols_m_per_v)
        reported.append(fit.uncertainty_m_per_v)
    scatter = float(np.std(est, ddof=1))
    # 200 repeats pin the scatter to about ±5 % (1σ); the reported standard uncertainty must be within 20 %.
    assert float(np.mean(reported)) == pytest.approx(scatter, rel=0.2)
    assert float(np.mean(est)) == pytest.approx(INVOLS, abs=3 * scatter / np.sqrt(200))


@pytest.mark.parametrize("case, message", [
    ("few", "too few points: 15"),
    ("noise", "no clear contact"),
    ("all_contact", "no clear contact: the slope after the best contact point"),
    ("touches_at_the_end", "too few points after the contact point"),
    ("bent", "non-linear contact: R^2"),
    ("curved", "non-linear contact: the slope changes by"),
    ("nan", "NaN"),
    ("lengths", "two 1-D arrays of one length"),
])
def test_ramps_without_a_trustworthy_invols_are_refused_with_the_reason(case: str, message: str) -> None:
    rng = np.random.default_rng(3)
    x, v = ramp(rng)
    if case == "few":
        x, v = x[:15], v[:15]
    elif case == "noise":
        v = rng.normal(0.0, 5e-3, x.size)
    elif case == "all_contact":
        v = x / INVOLS + rng.normal(0.0, 5e-3, x.size)
    elif case == "touches_at_the_end":
        x, v = ramp(rng, contact=2.99e-6)
    elif case == "bent":  # strong stiffening: a stop that gives, or a sensor leaving its linear range
        x, v = ramp(rng, curvature=0.3)
    elif case == "curved":  # 8 % slope change, little noise: R² stays above the threshold, the curvature does not
        x, v = ramp(rng, curvature=0.08, noise_v=0.2e-3)
    elif case == "nan":
        v[5] = np.nan
    elif case == "lengths":
        v = v[:-1]
    with pytest.raises(InvolsFitError, match=message.replace("^", r"\^")):
        fit_invols(x, v)


def test_a_mildly_curved_but_noisy_contact_within_the_limit_is_accepted() -> None:
    # 2 % slope change is within the 5 % limit: accepted, with the curvature reported.
    fit = fit_invols(*ramp(np.random.default_rng(5), curvature=0.02, noise_v=0.2e-3))
    assert 0.005 < fit.slope_change < 0.05


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1000.0, 1000.0)), min_size=0, max_size=80))
def test_any_ramp_gives_a_finite_fit_or_a_reason(points: list[tuple[float, float]]) -> None:
    x = np.array([p[0] for p in points], dtype=float)
    v = np.array([p[1] for p in points], dtype=float)
    try:
        fit = fit_invols(x, v)
    except InvolsFitError as exc:
        assert str(exc)
        return
    assert np.isfinite([fit.invols_m_per_v, fit.uncertainty_m_per_v, fit.r_squared]).all()
    assert fit.r_squared >= MIN_R_SQUARED
