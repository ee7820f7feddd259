"""Calibration records of a rig: cantilever stiffness, deflection and force sensitivity, piezo scales, travel.

All conversions are affine, `SI = scale · (V − offset)`, so an offset is the voltage that reads
zero. A record is data: it is stored with a date, selected per rig and snapshotted into every run.

For a deflection-sensor cantilever the force is F = K_eff · InvOLS · (V − offset): K_c comes from a
thermal tune, Sader's method, a reference lever (`kc_inputs`, computed in `hardware.cantilever`) or is
given; InvOLS [m/V] is measured per mount against a rigid stop (`hardware.invols`); K_eff = K_c ·
(L/(L − ΔL))³ corrects for a fibril attached ΔL from the free end. With an InvOLS the force sensitivity
is derived (and an explicit one must agree). Records without an InvOLS keep their own force sensitivity,
as before. docs/calibration.md describes the lab procedure.
"""

from __future__ import annotations

import datetime as _dt
import math
import unicodedata
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator, model_validator

from .cantilever import (
    KcEstimate,
    load_position_factor,
    reference_cantilever_kc,
    sader_kc,
    sho_mean_square_m2,
    thermal_tune_kc,
)

# Two numbers for one quantity (an explicit K_c or force sensitivity next to the inputs it derives from)
# must agree to this relative tolerance, else the record is refused.
AGREEMENT = 1e-4


class CalibrationError(ValueError):
    """A calibration record that cannot be used (missing scale, empty travel)."""


def _nonzero(value: float | None, name: str) -> None:
    if value is not None and (value == 0.0 or not math.isfinite(value)):
        raise ValueError(f"{name} must be finite and non-zero")


def _below(u: float, value: float, what: str) -> None:
    if not u < abs(value):
        raise ValueError(f"the uncertainty of {what} ({u:.6g}) must be smaller than {what} ({value:.6g})")


def _no_control_characters(v: str, allowed: str = "") -> str:
    # Databases refuse some control characters (PostgreSQL: NUL, also inside a JSON document).
    for ch in v:
        if ch not in allowed and unicodedata.category(ch) == "Cc":
            raise ValueError(f"must not contain control characters (found U+{ord(ch):04X})")
    return v


class _Inputs(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _printable(cls, v: Any) -> Any:
        return _no_control_characters(v) if isinstance(v, str) else v


class ThermalTune(_Inputs):
    """K_c = χ · k_B · T / ⟨z²⟩ from the thermal noise of the free lever (first flexural mode).

    ⟨z²⟩ is either the mean-square deflection of the first-mode peak [m²] or the zero-frequency level of a
    simple-harmonic-oscillator fit to it [m²/Hz] (then ⟨z²⟩ = π f₀ Q P_DC / 2). Both in metres: the PSD in V²
    converted with an InvOLS measured at the free end (include twice its relative uncertainty in ⟨z²⟩'s).
    χ: 0.8174 for an optical lever, 0.9707 for a displacement sensor (`hardware.cantilever.CHI_*`).
    """

    method: Literal["thermal_tune"] = "thermal_tune"
    temperature_k: float = Field(..., ge=200, le=400, description="temperature of the lever and medium [K]")
    temperature_uncertainty_k: float = Field(0.0, ge=0, description="standard uncertainty of T [K]")
    resonance_hz: float = Field(..., gt=0, le=1e8, description="first-mode resonance f0 in the medium [Hz]")
    resonance_uncertainty_hz: float = Field(0.0, ge=0, description="standard uncertainty of f0 [Hz]")
    quality_factor: float = Field(..., gt=0, le=1e7, description="quality factor Q of the first mode in the medium")
    quality_factor_uncertainty: float = Field(0.0, ge=0, description="standard uncertainty of Q")
    medium: str = Field(..., min_length=1, max_length=100, description="medium of the tune, e.g. 'air', 'PBS'")
    mean_square_deflection_m2: float | None = Field(None, gt=0, description="<z^2> of the first-mode peak [m^2]")
    mean_square_deflection_uncertainty_m2: float = Field(0.0, ge=0, description="standard uncertainty of <z^2> [m^2]")
    psd_fit_dc_m2_per_hz: float | None = Field(
        None, gt=0, description="zero-frequency level P_DC of a harmonic-oscillator fit to the peak [m^2/Hz] (instead of <z^2>)")
    psd_fit_dc_uncertainty_m2_per_hz: float = Field(0.0, ge=0, description="standard uncertainty of P_DC [m^2/Hz]")
    correction_factor: float = Field(..., gt=0, le=2, description="chi: 0.8174 optical lever, 0.9707 displacement sensor (first mode)")
    correction_factor_uncertainty: float = Field(0.0, ge=0, description="standard uncertainty of chi")

    @model_validator(mode="after")
    def _one_amplitude(self) -> ThermalTune:
        if (self.mean_square_deflection_m2 is None) == (self.psd_fit_dc_m2_per_hz is None):
            raise ValueError("give exactly one of mean_square_deflection_m2 and psd_fit_dc_m2_per_hz")
        _below(self.temperature_uncertainty_k, self.temperature_k, "temperature_k")
        _below(self.correction_factor_uncertainty, self.correction_factor, "correction_factor")
        if self.mean_square_deflection_m2 is not None:
            _below(self.mean_square_deflection_uncertainty_m2, self.mean_square_deflection_m2, "mean_square_deflection_m2")
        if self.psd_fit_dc_m2_per_hz is not None:
            _below(self.psd_fit_dc_uncertainty_m2_per_hz, self.psd_fit_dc_m2_per_hz, "psd_fit_dc_m2_per_hz")
            _below(self.resonance_uncertainty_hz, self.resonance_hz, "resonance_hz")
            _below(self.quality_factor_uncertainty, self.quality_factor, "quality_factor")
        return self

    def mean_square_m2(self) -> tuple[float, float]:
        """⟨z²⟩ [m²] and its standard uncertainty."""
        if self.mean_square_deflection_m2 is not None:
            return self.mean_square_deflection_m2, self.mean_square_deflection_uncertainty_m2
        assert self.psd_fit_dc_m2_per_hz is not None
        ms = sho_mean_square_m2(self.psd_fit_dc_m2_per_hz, self.resonance_hz, self.quality_factor)
        rel = math.hypot(self.psd_fit_dc_uncertainty_m2_per_hz / self.psd_fit_dc_m2_per_hz,
                         self.resonance_uncertainty_hz / self.resonance_hz,
                         self.quality_factor_uncertainty / self.quality_factor)
        return ms, ms * rel

    def estimate(self) -> KcEstimate:
        ms, u_ms = self.mean_square_m2()
        return thermal_tune_kc(self.temperature_k, ms, self.correction_factor,
                               temperature_uncertainty_k=self.temperature_uncertainty_k, mean_square_uncertainty_m2=u_ms,
                               chi_uncertainty=self.correction_factor_uncertainty)

    def label(self) -> str:
        return f"thermal tune in {self.medium}"


class Sader(_Inputs):
    """K_c = 0.1906 ρ b² L Q Γ_i(Re) ω² (Sader, Chon, Mulvaney 1999) for a rectangular lever in a fluid."""

    method: Literal["sader"] = "sader"
    length_m: float = Field(..., gt=0, le=0.1, description="plan-view length L [m]")
    length_uncertainty_m: float = Field(0.0, ge=0, description="standard uncertainty of L [m]")
    width_m: float = Field(..., gt=0, le=0.1, description="plan-view width b [m]")
    width_uncertainty_m: float = Field(0.0, ge=0, description="standard uncertainty of b [m]")
    resonance_hz: float = Field(..., gt=0, le=1e8, description="fundamental resonance f0 in the fluid [Hz]")
    resonance_uncertainty_hz: float = Field(0.0, ge=0, description="standard uncertainty of f0 [Hz]")
    quality_factor: float = Field(..., gt=1, le=1e7, description="quality factor Q in the fluid (the method assumes Q >> 1)")
    quality_factor_uncertainty: float = Field(0.0, ge=0, description="standard uncertainty of Q")
    fluid_density_kg_per_m3: float = Field(..., gt=0, le=2e4, description="fluid density rho [kg/m^3], air 1.18")
    fluid_density_uncertainty_kg_per_m3: float = Field(0.0, ge=0, description="standard uncertainty of rho [kg/m^3]")
    fluid_viscosity_pa_s: float = Field(..., gt=0, le=10, description="fluid dynamic viscosity eta [Pa s], air 1.86e-5")
    fluid_viscosity_uncertainty_pa_s: float = Field(0.0, ge=0, description="standard uncertainty of eta [Pa s]")
    medium: str = Field("air", min_length=1, max_length=100, description="the fluid, e.g. 'air'")

    @model_validator(mode="after")
    def _shape(self) -> Sader:
        if self.length_m < 3 * self.width_m:
            raise ValueError(f"Sader's rectangular-lever method needs L >= 3 b (got L = {self.length_m:.4g} m, "
                             f"b = {self.width_m:.4g} m): it treats the lever as a long thin beam")
        for name, u_name in (("length_m", "length_uncertainty_m"), ("width_m", "width_uncertainty_m"),
                             ("resonance_hz", "resonance_uncertainty_hz"), ("quality_factor", "quality_factor_uncertainty"),
                             ("fluid_density_kg_per_m3", "fluid_density_uncertainty_kg_per_m3"),
                             ("fluid_viscosity_pa_s", "fluid_viscosity_uncertainty_pa_s")):
            _below(getattr(self, u_name), getattr(self, name), name)
        self.estimate()  # the Reynolds number's range, with its message
        return self

    def estimate(self) -> KcEstimate:
        return sader_kc(self.length_m, self.width_m, self.resonance_hz, self.quality_factor,
                        self.fluid_density_kg_per_m3, self.fluid_viscosity_pa_s,
                        length_uncertainty_m=self.length_uncertainty_m, width_uncertainty_m=self.width_uncertainty_m,
                        resonance_uncertainty_hz=self.resonance_uncertainty_hz,
                        quality_factor_uncertainty=self.quality_factor_uncertainty,
                        density_uncertainty_kg_per_m3=self.fluid_density_uncertainty_kg_per_m3,
                        viscosity_uncertainty_pa_s=self.fluid_viscosity_uncertainty_pa_s)

    def label(self) -> str:
        return f"Sader method in {self.medium}"


class ReferenceCantilever(_Inputs):
    """K_c = K_ref,eff · cos²θ · (S_hard/S_ref − 1): the lever pressed on a rigid surface and on a reference lever.

    S are deflection signal per piezo displacement [V/m]; K_ref,eff = K_ref · (L_ref/(L_ref − ΔL_ref))³ when
    the reference is touched ΔL_ref from its free end.
    """

    method: Literal["reference_cantilever"] = "reference_cantilever"
    reference_kc_n_per_m: float = Field(..., ge=1e-3, le=1e4, description="reference lever's end-loaded stiffness K_ref [N/m]")
    reference_kc_uncertainty_n_per_m: float = Field(0.0, ge=0, description="standard uncertainty of K_ref [N/m]")
    reference_name: str = Field("", max_length=200, description="which reference lever (serial, certificate)")
    slope_hard_v_per_m: float = Field(..., description="sensor signal per piezo displacement on a rigid surface S_hard [V/m]")
    slope_hard_uncertainty_v_per_m: float = Field(0.0, ge=0, description="standard uncertainty of S_hard [V/m]")
    slope_on_reference_v_per_m: float = Field(..., description="sensor signal per piezo displacement on the reference S_ref [V/m]")
    slope_on_reference_uncertainty_v_per_m: float = Field(0.0, ge=0, description="standard uncertainty of S_ref [V/m]")
    tilt_deg: float = Field(0.0, ge=0, lt=45, description="tilt of the lever to the reference theta [deg]")
    tilt_uncertainty_deg: float = Field(0.0, ge=0, le=45, description="standard uncertainty of theta [deg]")
    reference_length_m: float | None = Field(None, gt=0, le=0.1, description="reference lever length L_ref [m] (with the offset)")
    reference_load_offset_m: float = Field(0.0, ge=0, description="contact point's distance from the reference's free end [m]")

    @model_validator(mode="after")
    def _check(self) -> ReferenceCantilever:
        _below(self.reference_kc_uncertainty_n_per_m, self.reference_kc_n_per_m, "reference_kc_n_per_m")
        if self.reference_load_offset_m and self.reference_length_m is None:
            raise ValueError("reference_load_offset_m needs reference_length_m")
        if self.reference_length_m is not None and not self.reference_load_offset_m < self.reference_length_m:
            raise ValueError(f"reference_load_offset_m ({self.reference_load_offset_m:g} m) must be smaller than "
                             f"reference_length_m ({self.reference_length_m:g} m)")
        self.estimate()  # the slopes' checks (same sign, S_ref < S_hard) with their messages
        return self

    def estimate(self) -> KcEstimate:
        factor = (load_position_factor(self.reference_length_m, self.reference_load_offset_m)
                  if self.reference_length_m is not None else 1.0)
        return reference_cantilever_kc(self.reference_kc_n_per_m * factor, self.slope_hard_v_per_m,
                                       self.slope_on_reference_v_per_m, tilt_deg=self.tilt_deg,
                                       reference_kc_uncertainty_n_per_m=self.reference_kc_uncertainty_n_per_m * factor,
                                       slope_hard_uncertainty_v_per_m=self.slope_hard_uncertainty_v_per_m,
                                       slope_on_reference_uncertainty_v_per_m=self.slope_on_reference_uncertainty_v_per_m,
                                       tilt_uncertainty_deg=self.tilt_uncertainty_deg)

    def label(self) -> str:
        return "reference cantilever" + (f" {self.reference_name}" if self.reference_name else "")


KcInputs = Annotated[ThermalTune | Sader | ReferenceCantilever, Field(discriminator="method")]
_KC_INPUTS: TypeAdapter[ThermalTune | Sader | ReferenceCantilever] = TypeAdapter(KcInputs)


def _number(v: object) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= AGREEMENT * max(abs(a), abs(b))


class Calibration(BaseModel):
    """One rig's calibration (SI units; scales in SI per volt, offsets in volts)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rig_name: str = Field(..., min_length=1, max_length=100, description="rig the record belongs to")
    calibrated_on: _dt.date = Field(..., description="date the calibration was made")
    kc_n_per_m: float = Field(..., ge=1e-3, le=1e4, strict=True, description="cantilever spring constant K_c [N/m] (1 mN/m … 10 kN/m)")
    kc_uncertainty_n_per_m: float = Field(0.0, ge=0, strict=True, description="standard uncertainty of K_c [N/m]")
    kc_method: str = Field(..., min_length=1, max_length=100, description="how K_c was found, e.g. 'thermal tune'")
    kc_inputs: KcInputs | None = Field(
        None, description="the measurement K_c is computed from (thermal tune, Sader, reference cantilever); "
        "without it K_c is given. K_c, its uncertainty and kc_method are then derived when left out (an explicit "
        "uncertainty may be larger than the inputs', to add the method's own, not smaller)")
    kc_measured_on: _dt.date | None = Field(None, description="date K_c was measured, when it is older than the record")
    lever_length_m: float | None = Field(None, strict=True, gt=0, le=0.1, description="lever length L, clamp to free end [m] (for the load position)")
    lever_length_uncertainty_m: float = Field(0.0, strict=True, ge=0, description="standard uncertainty of L [m]")
    load_offset_m: float | None = Field(
        None, strict=True, ge=0, description="distance ΔL of the fibril's attachment from the lever's free end [m]: K_eff = K_c (L/(L-ΔL))^3")
    load_offset_uncertainty_m: float = Field(0.0, strict=True, ge=0, description="standard uncertainty of ΔL [m]")
    invols_m_per_v: float | None = Field(
        None, strict=True, description="deflection sensitivity InvOLS [m/V] at the load point (its sign is the sensor's polarity)")
    invols_uncertainty_m_per_v: float = Field(0.0, strict=True, ge=0, description="standard uncertainty of InvOLS [m/V]")
    invols_measured_on: _dt.date | None = Field(None, description="date InvOLS was measured (on this mount)")
    invols_method: str | None = Field(None, min_length=1, max_length=300, description="how InvOLS was measured")
    force_sensitivity_n_per_v: float = Field(
        ..., strict=True, description="force-sensor sensitivity [N/V]; derived as K_eff·InvOLS when InvOLS is given")
    force_sensitivity_uncertainty_n_per_v: float | None = Field(
        None, strict=True, ge=0, description="standard uncertainty of a force sensitivity given without InvOLS [N/V]")
    force_offset_v: float = Field(0.0, strict=True, description="force-sensor output at zero force [V]")
    piezo_command_scale_m_per_v: float | None = Field(
        None, strict=True, description="piezo amplifier input scale [m/V] (DAQ rigs; a GCS controller scales its own axis)"
    )
    piezo_command_offset_v: float = Field(0.0, strict=True, description="amplifier input that puts the piezo at 0 m [V]")
    piezo_monitor_scale_m_per_v: float | None = Field(
        None, strict=True, description="piezo position-monitor scale [m/V] (DAQ rigs)"
    )
    piezo_monitor_offset_v: float = Field(0.0, strict=True, description="position-monitor output at 0 m [V]")
    travel_min_m: float = Field(0.0, strict=True, description="lowest calibrated piezo position [m]")
    travel_max_m: float = Field(100e-6, strict=True, description="highest calibrated piezo position [m]")
    notes: str = Field("", max_length=2000, description="free text: sensor serials, who calibrated")
    derived_from_record: int | None = Field(
        None, ge=1, le=2**31 - 1, description="id of the stored record this one was derived from (a fresh InvOLS)")

    @model_validator(mode="before")
    @classmethod
    def _derive(cls, data: Any) -> Any:
        """Fill K_c (± u, method) from kc_inputs and the force sensitivity from K_eff·InvOLS where left out."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        raw = data.get("kc_inputs")
        if raw is not None:
            try:
                inputs = _KC_INPUTS.validate_python(raw)
            except ValidationError:
                # Field validation reports what is wrong with kc_inputs; these keep that the only error.
                data.setdefault("kc_n_per_m", 1.0)
                data.setdefault("kc_method", "-")
                data.setdefault("force_sensitivity_n_per_v", 1.0)
                return data
            est = inputs.estimate()
            data.setdefault("kc_n_per_m", est.kc_n_per_m)
            data.setdefault("kc_uncertainty_n_per_m", est.uncertainty_n_per_m)
            data.setdefault("kc_method", inputs.label())
        invols, kc = _number(data.get("invols_m_per_v")), _number(data.get("kc_n_per_m"))
        if invols is not None and kc is not None and "force_sensitivity_n_per_v" not in data:
            length, offset = _number(data.get("lever_length_m")), _number(data.get("load_offset_m"))
            factor = 1.0
            if length is not None and offset is not None and 0 <= offset < length:
                factor = load_position_factor(length, offset)
            data["force_sensitivity_n_per_v"] = kc * factor * invols
        return data

    @field_validator("rig_name", "kc_method", "invols_method", "notes")
    @classmethod
    def _printable(cls, v: str | None, info: object) -> str | None:
        # Line breaks are fine in notes.
        allowed = "\t\n\r" if getattr(info, "field_name", "") == "notes" else ""
        return None if v is None else _no_control_characters(v, allowed)

    @model_validator(mode="after")
    def _check(self) -> Calibration:
        if self.invols_m_per_v is not None and not 1e-12 <= abs(self.invols_m_per_v) <= 1e-2:  # NaN fails too
            raise ValueError(f"invols_m_per_v = {self.invols_m_per_v:.6g} m/V must be finite, 1 pm/V … 10 mm/V in magnitude")
        _nonzero(self.force_sensitivity_n_per_v, "force_sensitivity_n_per_v")
        _nonzero(self.piezo_command_scale_m_per_v, "piezo_command_scale_m_per_v")
        _nonzero(self.piezo_monitor_scale_m_per_v, "piezo_monitor_scale_m_per_v")
        for name in ("kc_uncertainty_n_per_m", "force_offset_v", "piezo_command_offset_v", "piezo_monitor_offset_v",
                     "travel_min_m", "travel_max_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if not self.travel_min_m < self.travel_max_m:
            raise ValueError(f"calibrated travel is empty: {self.travel_min_m} m .. {self.travel_max_m} m")
        if self.kc_uncertainty_n_per_m >= self.kc_n_per_m:
            raise ValueError("K_c uncertainty must be smaller than K_c")
        if self.kc_inputs is not None:
            est = self.kc_inputs.estimate()
            if not _close(self.kc_n_per_m, est.kc_n_per_m):
                raise ValueError(f"kc_n_per_m = {self.kc_n_per_m:.6g} N/m disagrees with the {est.kc_n_per_m:.6g} N/m its "
                                 f"{self.kc_inputs.label()} inputs give; leave kc_n_per_m out to have it derived")
            # An explicit uncertainty may add what the inputs do not carry (the method's own, systematic
            # terms), but cannot be smaller than what they propagate to.
            if self.kc_uncertainty_n_per_m < est.uncertainty_n_per_m and not _close(self.kc_uncertainty_n_per_m, est.uncertainty_n_per_m):
                raise ValueError(f"kc_uncertainty_n_per_m = {self.kc_uncertainty_n_per_m:.6g} N/m is smaller than the "
                                 f"{est.uncertainty_n_per_m:.6g} N/m its inputs give; leave it out to have it derived")
        if (self.lever_length_m is None) != (self.load_offset_m is None):
            raise ValueError("the load-position correction needs both lever_length_m and load_offset_m")
        if self.lever_length_m is not None and self.load_offset_m is not None:
            if not self.load_offset_m < self.lever_length_m:
                raise ValueError(f"load_offset_m ({self.load_offset_m:.6g} m) must be smaller than lever_length_m "
                                 f"({self.lever_length_m:.6g} m)")
            _below(self.lever_length_uncertainty_m, self.lever_length_m, "lever_length_m")
        if self.invols_m_per_v is None:
            for name in ("invols_measured_on", "invols_method"):
                if getattr(self, name) is not None:
                    raise ValueError(f"{name} is given without invols_m_per_v")
            if self.invols_uncertainty_m_per_v:
                raise ValueError("invols_uncertainty_m_per_v is given without invols_m_per_v")
        else:
            _below(self.invols_uncertainty_m_per_v, self.invols_m_per_v, "invols_m_per_v")
            if self.invols_measured_on is None or self.invols_method is None:
                raise ValueError("an InvOLS needs its date (invols_measured_on) and how it was measured (invols_method)")
            derived = self.kc_effective_n_per_m * self.invols_m_per_v
            if not _close(self.force_sensitivity_n_per_v, derived):
                raise ValueError(
                    f"force_sensitivity_n_per_v = {self.force_sensitivity_n_per_v:.6g} N/V disagrees with K_eff·InvOLS = "
                    f"{self.kc_effective_n_per_m:.6g} N/m × {self.invols_m_per_v:.6g} m/V = {derived:.6g} N/V; "
                    "leave force_sensitivity_n_per_v out to have it derived")
            if self.force_sensitivity_uncertainty_n_per_v is not None:
                raise ValueError("force_sensitivity_uncertainty_n_per_v is derived from K_c and InvOLS when InvOLS is given; leave it out")
        if self.force_sensitivity_uncertainty_n_per_v is not None:
            _below(self.force_sensitivity_uncertainty_n_per_v, self.force_sensitivity_n_per_v, "force_sensitivity_n_per_v")
        return self

    # -- stiffness and its uncertainty ---------------------------------------------------------
    @property
    def load_position_factor(self) -> float:
        """(L/(L − ΔL))³, 1 without a load-position correction."""
        if self.lever_length_m is None or self.load_offset_m is None:
            return 1.0
        return load_position_factor(self.lever_length_m, self.load_offset_m)

    @property
    def kc_effective_n_per_m(self) -> float:
        """Stiffness where the fibril pulls [N/m]: K_c · (L/(L − ΔL))³ (K_c without the correction)."""
        return self.kc_n_per_m * self.load_position_factor

    @property
    def kc_uncertainty(self) -> float:
        """Standard uncertainty of K_c [N/m]."""
        return self.kc_uncertainty_n_per_m

    def kc_relative_uncertainty(self) -> float:
        return self.kc_uncertainty_n_per_m / self.kc_n_per_m

    def kc_effective_relative_uncertainty(self) -> float:
        """u(K_eff)/K_eff: K_c's, with ∂lnK_eff/∂ΔL = 3/(L − ΔL) and ∂lnK_eff/∂L = −3ΔL/(L(L − ΔL))."""
        terms = [self.kc_relative_uncertainty()]
        if self.lever_length_m is not None and self.load_offset_m is not None:
            a = self.lever_length_m - self.load_offset_m
            terms.append(3.0 / a * self.load_offset_uncertainty_m)
            terms.append(3.0 * self.load_offset_m / (self.lever_length_m * a) * self.lever_length_uncertainty_m)
        return math.sqrt(sum(t * t for t in terms))

    def invols_relative_uncertainty(self) -> float | None:
        if self.invols_m_per_v is None:
            return None
        return self.invols_uncertainty_m_per_v / abs(self.invols_m_per_v)

    def force_relative_uncertainty(self) -> float | None:
        """u(F)/F from the calibration: √(u_rel(K_eff)² + u_rel(InvOLS)²) with an InvOLS, else the given force
        sensitivity's own relative uncertainty (None when the record does not state one)."""
        inv = self.invols_relative_uncertainty()
        if inv is not None:
            return math.hypot(self.kc_effective_relative_uncertainty(), inv)
        if self.force_sensitivity_uncertainty_n_per_v is None:
            return None
        return self.force_sensitivity_uncertainty_n_per_v / abs(self.force_sensitivity_n_per_v)

    def with_invols(self, invols_m_per_v: float, uncertainty_m_per_v: float, measured_on: _dt.date, method: str,
                    **changes: Any) -> Calibration:
        """A new record: this one with a fresh InvOLS (and its derived force sensitivity), dated `measured_on`."""
        doc = self.model_dump()
        for name in ("force_sensitivity_n_per_v", "force_sensitivity_uncertainty_n_per_v"):
            doc.pop(name)
        doc.update(invols_m_per_v=invols_m_per_v, invols_uncertainty_m_per_v=uncertainty_m_per_v,
                   invols_measured_on=measured_on, invols_method=method, calibrated_on=measured_on,
                   kc_measured_on=self.kc_measured_on or self.calibrated_on, **changes)
        return Calibration.model_validate(doc)

    # -- force sensor ---------------------------------------------------------------------
    def force_n(self, volts: float) -> float:
        """Force [N] from the force-sensor voltage [V]."""
        return self.force_sensitivity_n_per_v * (volts - self.force_offset_v)

    def force_volts(self, force_n: float) -> float:
        """Force-sensor voltage [V] that reads force_n [N]."""
        return force_n / self.force_sensitivity_n_per_v + self.force_offset_v

    def deflection_m(self, force_n: float) -> float:
        """Cantilever deflection at the load point x_c = f_c / K_eff [m] (K_c without a load-position correction)."""
        return force_n / self.kc_effective_n_per_m

    # -- piezo ----------------------------------------------------------------------------
    def _command_scale(self) -> float:
        if self.piezo_command_scale_m_per_v is None:
            raise CalibrationError(f"calibration of {self.rig_name!r} has no piezo command scale [m/V]")
        return self.piezo_command_scale_m_per_v

    def _monitor_scale(self) -> float:
        if self.piezo_monitor_scale_m_per_v is None:
            raise CalibrationError(f"calibration of {self.rig_name!r} has no piezo monitor scale [m/V]")
        return self.piezo_monitor_scale_m_per_v

    def command_volts(self, x_p_m: float) -> float:
        """Amplifier input [V] for a piezo position [m] (not clamped)."""
        return x_p_m / self._command_scale() + self.piezo_command_offset_v

    def command_position_m(self, volts: float) -> float:
        """Piezo position [m] an amplifier input [V] commands."""
        return self._command_scale() * (volts - self.piezo_command_offset_v)

    def monitor_position_m(self, volts: float) -> float:
        """Piezo position [m] from the position-monitor voltage [V]."""
        return self._monitor_scale() * (volts - self.piezo_monitor_offset_v)

    def monitor_volts(self, x_p_m: float) -> float:
        """Position-monitor voltage [V] at a piezo position [m]."""
        return x_p_m / self._monitor_scale() + self.piezo_monitor_offset_v

    def clamp_position_m(self, x_p_m: float) -> float:
        """x_p_m [m] clamped to the calibrated travel."""
        lo, hi = self.travel_min_m, self.travel_max_m
        return lo if x_p_m < lo else hi if x_p_m > hi else x_p_m

    def summary(self) -> str:
        """One line for an operator: rig, date, K_c ± u (method), force sensitivity."""
        return (
            f"{self.rig_name} calibrated {self.calibrated_on.isoformat()}: "
            f"Kc = {self.kc_n_per_m:.4g} ± {self.kc_uncertainty_n_per_m:.2g} N/m ({self.kc_method}), "
            f"force {self.force_sensitivity_n_per_v * 1e6:.4g} uN/V from {self.force_offset_v:+.4g} V, "
            f"travel {self.travel_min_m * 1e6:.4g}..{self.travel_max_m * 1e6:.4g} um"
            + (f", InvOLS {self.invols_m_per_v * 1e9:.4g} ± {self.invols_uncertainty_m_per_v * 1e9:.2g} nm/V "
               f"({self.invols_measured_on})" if self.invols_m_per_v is not None else "")
            + (f", K_eff = {self.kc_effective_n_per_m:.4g} N/m at {self.load_offset_m * 1e6:.4g} um from the free end"
               if self.load_offset_m else "")
        )
