"""Calibration records: affine volts ↔ SI conversions, clamping to the travel, validation, storage round trip."""

from __future__ import annotations

import datetime
import math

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


# -- deflection sensitivity, K_c from its measurement, load position ----------------------------------------
DOCS_RECORD = {"rig_name": "rig A", "calibrated_on": "2026-03-01",
               "kc_n_per_m": 5.0, "kc_uncertainty_n_per_m": 0.2, "kc_method": "thermal tune",
               "force_sensitivity_n_per_v": 2e-6, "force_offset_v": 0.05,
               "piezo_command_scale_m_per_v": 10e-6, "piezo_command_offset_v": 0.0,
               "piezo_monitor_scale_m_per_v": 10e-6, "piezo_monitor_offset_v": 0.0,
               "travel_min_m": 0.0, "travel_max_m": 100e-6}
INVOLS = {"invols_m_per_v": 4.1e-7, "invols_uncertainty_m_per_v": 0.082e-7, "invols_measured_on": "2026-03-02",
          "invols_method": "contact ramp against a rigid stop"}
TUNE = {"method": "thermal_tune", "temperature_k": 296.0, "temperature_uncertainty_k": 1.0, "resonance_hz": 31e3,
        "quality_factor": 45.0, "medium": "air", "mean_square_deflection_m2": 6.6e-22,
        "mean_square_deflection_uncertainty_m2": 0.33e-22, "correction_factor": 0.8174}


def _doc(**kw: object) -> dict[str, object]:
    d = {k: v for k, v in DOCS_RECORD.items() if k not in kw or kw[k] is not None}
    d.update({k: v for k, v in kw.items() if v is not None})
    return d


def test_records_of_today_load_unchanged_without_an_invols() -> None:
    c = Calibration.model_validate(DOCS_RECORD)
    assert c.invols_m_per_v is None and c.kc_inputs is None and c.force_sensitivity_n_per_v == 2e-6
    assert c.kc_effective_n_per_m == 5.0 and c.force_relative_uncertainty() is None
    assert c.kc_relative_uncertainty() == pytest.approx(0.04)
    assert c.model_dump(mode="json", exclude_defaults=True).keys() <= DOCS_RECORD.keys()


def test_with_an_invols_the_force_sensitivity_is_derived_with_its_uncertainty() -> None:
    base = {k: v for k, v in DOCS_RECORD.items() if k != "force_sensitivity_n_per_v"}
    c = Calibration.model_validate({**base, **INVOLS})
    assert c.force_sensitivity_n_per_v == pytest.approx(5.0 * 4.1e-7)
    assert c.force_n(1.05) == pytest.approx(5.0 * 4.1e-7 * 1.0)
    # Relative uncertainties in quadrature: 4 % (K_c) and 2 % (InvOLS).
    assert c.force_relative_uncertainty() == pytest.approx(math.hypot(0.04, 0.02))
    # The deflection f/K_c is InvOLS·(V − offset) whatever K_c is.
    assert c.deflection_m(c.force_n(1.05)) == pytest.approx(4.1e-7)
    assert Calibration.model_validate_json(c.model_dump_json()) == c
    assert "InvOLS 410 ± 8.2 nm/V (2026-03-02)" in c.summary()


def test_an_explicit_force_sensitivity_must_agree_with_kc_times_invols() -> None:
    assert Calibration.model_validate({**DOCS_RECORD, **INVOLS, "force_sensitivity_n_per_v": 2.05e-6})
    with pytest.raises(ValidationError) as exc:
        Calibration.model_validate({**DOCS_RECORD, **INVOLS})  # 2 uN/V given, 5 N/m × 410 nm/V = 2.05 uN/V
    msg = str(exc.value)
    assert "force_sensitivity_n_per_v = 2e-06 N/V disagrees" in msg and "2.05e-06 N/V" in msg and "4.1e-07 m/V" in msg


@pytest.mark.parametrize("change, message", [
    ({"invols_measured_on": None}, "needs its date"),
    ({"invols_m_per_v": 0.0}, "must be finite, 1 pm/V"),
    ({"invols_uncertainty_m_per_v": 5e-7}, "must be smaller than invols_m_per_v"),
])
def test_bad_invols_fields_are_refused(change: dict[str, object], message: str) -> None:
    base = {k: v for k, v in DOCS_RECORD.items() if k != "force_sensitivity_n_per_v"}
    doc = {**base, **INVOLS, **change}
    doc = {k: v for k, v in doc.items() if v is not None}
    with pytest.raises(ValidationError, match=message):
        Calibration.model_validate(doc)
    with pytest.raises(ValidationError, match="invols_method is given without invols_m_per_v"):
        Calibration.model_validate({**DOCS_RECORD, "invols_method": "ramp"})


def test_kc_is_derived_from_thermal_tune_inputs_and_an_explicit_one_must_agree() -> None:
    base = {k: v for k, v in DOCS_RECORD.items() if k not in ("kc_n_per_m", "kc_uncertainty_n_per_m", "kc_method",
                                                              "force_sensitivity_n_per_v")}
    c = Calibration.model_validate({**base, "kc_inputs": TUNE, **INVOLS})
    kc = 0.8174 * 1.380649e-23 * 296.0 / 6.6e-22
    assert c.kc_n_per_m == pytest.approx(kc) and c.kc_method == "thermal tune in air"
    assert c.kc_relative_uncertainty() == pytest.approx(math.hypot(1 / 296, 0.05))
    assert c.force_sensitivity_n_per_v == pytest.approx(kc * 4.1e-7)
    assert c.force_relative_uncertainty() == pytest.approx(math.sqrt((1 / 296) ** 2 + 0.05**2 + 0.02**2))
    assert Calibration.model_validate_json(c.model_dump_json()) == c
    with pytest.raises(ValidationError, match=r"kc_n_per_m = 5 N/m disagrees with the 5.06\d* N/m its thermal tune"):
        Calibration.model_validate({**base, "kc_inputs": TUNE, "kc_n_per_m": 5.0, **INVOLS})
    # An uncertainty above the inputs' (a method term added) is kept; one below is refused.
    wider = Calibration.model_validate({**base, "kc_inputs": TUNE, "kc_uncertainty_n_per_m": 0.1 * kc, **INVOLS})
    assert wider.kc_relative_uncertainty() == pytest.approx(0.1)
    with pytest.raises(ValidationError, match="is smaller than the 0.25"):
        Calibration.model_validate({**base, "kc_inputs": TUNE, "kc_uncertainty_n_per_m": 0.01 * kc, **INVOLS})
    with pytest.raises(ValidationError, match="exactly one of mean_square_deflection_m2 and psd_fit_dc_m2_per_hz"):
        Calibration.model_validate({**base, "kc_inputs": {**TUNE, "psd_fit_dc_m2_per_hz": 1e-26}, **INVOLS})


def test_sader_and_reference_inputs_give_kc_with_their_method() -> None:
    base = {k: v for k, v in DOCS_RECORD.items() if k not in ("kc_n_per_m", "kc_uncertainty_n_per_m", "kc_method")}
    sader = Calibration.model_validate({**base, "kc_inputs": {
        "method": "sader", "length_m": 200e-6, "width_m": 30e-6, "resonance_hz": 60e3, "quality_factor": 120,
        "fluid_density_kg_per_m3": 1.18, "fluid_viscosity_pa_s": 1.86e-5, "length_uncertainty_m": 2e-6}})
    assert sader.kc_method == "Sader method in air" and sader.kc_relative_uncertainty() == pytest.approx(0.01, rel=1e-3)
    ref = Calibration.model_validate({**base, "kc_inputs": {
        "method": "reference_cantilever", "reference_kc_n_per_m": 4.0, "slope_hard_v_per_m": 2.5e6,
        "slope_on_reference_v_per_m": 1.25e6, "reference_name": "CLFC-NOBO #3"}})
    assert ref.kc_n_per_m == pytest.approx(4.0) and ref.kc_method == "reference cantilever CLFC-NOBO #3"
    with pytest.raises(ValidationError, match="L >= 3 b"):
        Calibration.model_validate({**base, "kc_inputs": {
            "method": "sader", "length_m": 60e-6, "width_m": 30e-6, "resonance_hz": 60e3, "quality_factor": 120,
            "fluid_density_kg_per_m3": 1.18, "fluid_viscosity_pa_s": 1.86e-5}})
    with pytest.raises(ValidationError, match="must be smaller than on the rigid surface"):
        Calibration.model_validate({**base, "kc_inputs": {
            "method": "reference_cantilever", "reference_kc_n_per_m": 4.0, "slope_hard_v_per_m": 1e6,
            "slope_on_reference_v_per_m": 1.25e6}})


def test_load_position_raises_the_effective_stiffness_and_its_uncertainty() -> None:
    base = {k: v for k, v in DOCS_RECORD.items() if k != "force_sensitivity_n_per_v"}
    c = Calibration.model_validate({**base, **INVOLS, "lever_length_m": 200e-6, "load_offset_m": 10e-6,
                                    "load_offset_uncertainty_m": 2e-6})
    factor = (200 / 190) ** 3
    assert c.kc_effective_n_per_m == pytest.approx(5.0 * factor)
    assert c.force_sensitivity_n_per_v == pytest.approx(5.0 * factor * 4.1e-7)
    assert c.kc_effective_relative_uncertainty() == pytest.approx(math.hypot(0.04, 3 / 190e-6 * 2e-6))
    assert c.deflection_m(c.force_n(1.05)) == pytest.approx(4.1e-7)
    with pytest.raises(ValidationError, match="needs both lever_length_m and load_offset_m"):
        Calibration.model_validate({**DOCS_RECORD, "load_offset_m": 10e-6})
    with pytest.raises(ValidationError, match="must be smaller than lever_length_m"):
        Calibration.model_validate({**DOCS_RECORD, "lever_length_m": 200e-6, "load_offset_m": 200e-6})


def test_a_fresh_invols_makes_a_new_record_with_the_old_kc_and_its_date() -> None:
    old = Calibration.model_validate(DOCS_RECORD)
    new = old.with_invols(4.3e-7, 2e-9, datetime.date(2026, 4, 1), "contact ramp")
    assert new.calibrated_on == datetime.date(2026, 4, 1) and new.kc_measured_on == datetime.date(2026, 3, 1)
    assert new.kc_n_per_m == old.kc_n_per_m and new.force_sensitivity_n_per_v == pytest.approx(5.0 * 4.3e-7)
    assert old.invols_m_per_v is None  # records are not changed


@pytest.mark.parametrize("change", [{"invols_method": "ramp\u0000"}, {"kc_inputs": {**TUNE, "medium": "air\u0000"}}])
def test_control_characters_are_refused_in_the_new_text_fields_too(change: dict[str, object]) -> None:
    base = {k: v for k, v in DOCS_RECORD.items() if k not in ("force_sensitivity_n_per_v", "kc_n_per_m",
                                                              "kc_uncertainty_n_per_m", "kc_method")}
    with pytest.raises(ValidationError, match="control characters"):
        Calibration.model_validate({**base, "kc_inputs": TUNE, **INVOLS, **change})


def test_the_example_record_in_docs_calibration_validates() -> None:
    import json
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "calibration.md").read_text()
    block = re.search(r"```json\n(.*?)```", text, re.S)
    assert block is not None
    c = Calibration.model_validate(json.loads(block.group(1)))
    kc = 0.8174 * 1.380649e-23 * 296.0 / 6.6e-22
    assert c.kc_n_per_m == pytest.approx(kc)
    assert c.force_sensitivity_n_per_v == pytest.approx(kc * (350 / 342) ** 3 * 4.1e-7)
    assert c.force_relative_uncertainty() is not None and 0.05 < c.force_relative_uncertainty() < 0.06  # type: ignore[operator]
