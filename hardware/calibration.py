"""Calibration records of a rig: cantilever stiffness, force-sensor and piezo voltage scales, travel.

All conversions are affine, `SI = scale · (V − offset)`, so an offset is the voltage that reads
zero. A record is data: it is stored with a date, selected per rig and snapshotted into every run.
"""

from __future__ import annotations

import datetime as _dt
import math
import unicodedata

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class CalibrationError(ValueError):
    """A calibration record that cannot be used (missing scale, empty travel)."""


def _nonzero(value: float | None, name: str) -> None:
    if value is not None and (value == 0.0 or not math.isfinite(value)):
        raise ValueError(f"{name} must be finite and non-zero")


class Calibration(BaseModel):
    """One rig's calibration (SI units; scales in SI per volt, offsets in volts)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rig_name: str = Field(..., min_length=1, max_length=100, description="rig the record belongs to")
    calibrated_on: _dt.date = Field(..., description="date the calibration was made")
    kc_n_per_m: float = Field(..., ge=1e-3, le=1e4, strict=True, description="cantilever spring constant K_c [N/m] (1 mN/m … 10 kN/m)")
    kc_uncertainty_n_per_m: float = Field(0.0, ge=0, strict=True, description="standard uncertainty of K_c [N/m]")
    kc_method: str = Field(..., min_length=1, max_length=100, description="how K_c was found, e.g. 'thermal tune'")
    force_sensitivity_n_per_v: float = Field(..., strict=True, description="force-sensor sensitivity [N/V]")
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

    @field_validator("rig_name", "kc_method", "notes")
    @classmethod
    def _printable(cls, v: str, info: object) -> str:
        # Databases refuse some control characters (PostgreSQL: NUL); line breaks are fine in notes.
        allowed = "\t\n\r" if getattr(info, "field_name", "") == "notes" else ""
        for ch in v:
            if ch not in allowed and unicodedata.category(ch) == "Cc":
                raise ValueError(f"must not contain control characters (found U+{ord(ch):04X})")
        return v

    @model_validator(mode="after")
    def _check(self) -> Calibration:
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
        return self

    # -- force sensor ---------------------------------------------------------------------
    def force_n(self, volts: float) -> float:
        """Force [N] from the force-sensor voltage [V]."""
        return self.force_sensitivity_n_per_v * (volts - self.force_offset_v)

    def force_volts(self, force_n: float) -> float:
        """Force-sensor voltage [V] that reads force_n [N]."""
        return force_n / self.force_sensitivity_n_per_v + self.force_offset_v

    def deflection_m(self, force_n: float) -> float:
        """Cantilever deflection x_c = f_c / K_c [m]."""
        return force_n / self.kc_n_per_m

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
        )
