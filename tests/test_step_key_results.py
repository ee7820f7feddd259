"""A step run's key results and /api/results rows: raw figures against the command first, smoothed_* after."""

from __future__ import annotations

import pytest

from app.api.schemas import step_key_results
from app.simulation import StepExperiment, simulate
from controller import ControllerKind


def test_key_results_carry_the_raw_and_the_smoothed_figures_in_display_units() -> None:
    m = simulate(StepExperiment(controller=ControllerKind.TWO_DOF_MEC, duration_s=1.0, step_at_s=0.5)).metrics
    k = step_key_results(m.as_dict())
    assert k["overshoot_uN"] == pytest.approx(m.overshoot_n * 1e6)  # type: ignore[operator]
    assert k["overshoot_pct"] == m.overshoot_pct
    assert k["settling_time_s"] == m.settling_time_s
    assert k["settling_band_uN"] == pytest.approx(m.settling_band_n * 1e6)
    assert k["steady_state_error_uN"] == pytest.approx(m.steady_state_error_n * 1e6)
    assert k["smoothed_overshoot_uN"] == pytest.approx(m.smoothed.overshoot_n * 1e6)  # type: ignore[operator]
    assert k["smoothed_overshoot_pct"] == m.smoothed.overshoot_pct
    assert k["smoothed_settling_time_2pct_s"] == m.smoothed.settling_time_2pct_s
    assert k["smoothed_window_ms"] == pytest.approx(11.0)
    assert list(k)[:2] == ["overshoot_uN", "overshoot_pct"]


def test_a_step_stored_by_the_old_definitions_shows_its_figures_as_smoothed_only() -> None:
    """Before analysis version 2 `overshoot_n` and `settling_time_2pct_s` were the smoothed ones: not shown as raw."""
    old = {"step_n": 5e-7, "overshoot_n": 2e-8, "overshoot_pct": 4.0, "rise_time_s": 0.005, "time_to_90pct_s": 0.005,
           "settling_time_2pct_s": 0.4, "settling_time_5pct_s": 0.2, "steady_state_error_n": 1e-9}
    k = step_key_results(old)
    assert k["overshoot_uN"] is None and k["overshoot_pct"] is None and k["settling_time_s"] is None
    assert k["settling_band_uN"] is None and k["smoothed_window_ms"] is None
    assert k["smoothed_overshoot_uN"] == pytest.approx(0.02) and k["smoothed_overshoot_pct"] == 4.0
    assert k["smoothed_settling_time_2pct_s"] == 0.4
    assert k["rise_time_s"] == 0.005 and k["steady_state_error_uN"] == pytest.approx(1e-3)
