"""Calibration records: affine volts ↔ SI conversions, clamping to the travel, validation, storage round trip."""

from __future__ import annotations

import datetime

import pytest
from pydantic import ValidationError

from hardware.calibration import Calibration, CalibrationError

BASE = {
    "rig_name": "rig A",
    "calibrated_on": datetime.date(2026, 2, 14),
    "kc_n_per_m": 4.8,
    "kc_uncertainty_n_per_m": 0.3,
    "kc_method": "thermal tune",
    "force_sensitivity_n_per_v": 1.5e-6,
    "force_offset_v": -0.02,
    "piezo_command_scale_m_per_v": 10e-6,
    "piezo_command_offset_v": 0.5,
    "piezo_monitor_scale_m_per_v": 12.5e-6,
    "piezo_monitor_offset_v": 0.04,
    "travel_min_m": 2e-6,
    "travel_max_m": 95e-6,
}


def cal(**kw: object) -> Calibration:
    return Calibration(**{**BASE, **kw})  # type: ignore[arg-type]


def test_conversions_match_the_affine_formulas_and_invert() -> None:
    c = cal()
    assert c.force_n(1.98) == pytest.approx(1.5e-6 * 2.0)
    assert c.force_volts(3e-6) == pytest.approx(1.98)
    assert c.command_volts(40e-6) == pytest.approx(4.5)
    assert c.command_position_m(4.5) == pytest.approx(40e-6)
    assert c.monitor_position_m(2.04) == pytest.approx(25e-6)
    assert c.monitor_volts(25e-6) == pytest.approx(2.04)
    assert c.deflection_m(2.4e-6) == pytest.approx(0.5e-6)  # f / Kc


def test_clamp_to_the_calibrated_travel() -> None:
    c = cal()
    assert c.clamp_position_m(-1e-6) == 2e-6
    assert c.clamp_position_m(120e-6) == 95e-6
    assert c.clamp_position_m(50e-6) == 50e-6


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"travel_min_m": 50e-6, "travel_max_m": 50e-6}, "calibrated travel is empty"),
        ({"force_sensitivity_n_per_v": 0.0}, "force_sensitivity_n_per_v must be finite and non-zero"),
        ({"piezo_monitor_scale_m_per_v": float("inf")}, "piezo_monitor_scale_m_per_v must be finite"),
        ({"kc_uncertainty_n_per_m": 5.0}, "uncertainty must be smaller than K_c"),
        ({"kc_n_per_m": -1.0}, "greater than or equal to 0.001"),
        ({"kc_n_per_m": 5e-324}, "greater than or equal to 0.001"),
        ({"kc_method": ""}, "at least 1 character"),
    ],
)
def test_unusable_records_are_refused(change: dict[str, object], message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        cal(**change)


def test_missing_piezo_scale_is_a_calibration_error_only_when_used() -> None:
    c = cal(piezo_command_scale_m_per_v=None)
    assert c.monitor_position_m(0.04) == 0.0
    with pytest.raises(CalibrationError, match="'rig A' has no piezo command scale"):
        c.command_volts(1e-6)


def test_record_survives_a_json_round_trip_and_summarises_for_the_operator() -> None:
    c = cal()
    assert Calibration.model_validate_json(c.model_dump_json()) == c
    assert c.summary() == (
        "rig A calibrated 2026-02-14: Kc = 4.8 ± 0.3 N/m (thermal tune), "
        "force 1.5 uN/V from -0.02 V, travel 2..95 um"
    )
