"""Parameters of the control law, as validated data with the paper's Table 1 defaults (SI units)."""

from __future__ import annotations

from enum import Enum

from pydantic import BaseModel, ConfigDict, Field, model_validator


class ControllerKind(str, Enum):
    """The three controllers the paper compares (Sec. IV)."""

    FB = "fb"
    TWO_DOF = "2dof"
    TWO_DOF_MEC = "2dof-mec"


class NominalModel(BaseModel):
    """Nominal cantilever and fibril model G_c^nom, G_f^nom (eq. 6–7)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kc_n_per_m: float = Field(5.0, gt=0, le=1e3, description="cantilever spring constant K_c^nom [N/m]")
    kf_n_per_m: float = Field(0.33, gt=0, le=1e3, description="fibril spring coefficient K_f^nom [N/m]")
    df_ns_per_m: float = Field(0.05, gt=0, le=1e3, description="fibril damper coefficient D_f^nom [N·s/m]")
    mf_kg: float = Field(1e-5, gt=0, le=1.0, description="fibril mass coefficient M_f^nom [kg] (0.01 g)")


class PIGains(BaseModel):
    """Feedback PI gains of C_FB = K_p + K_i/s (eq. 10), from force error [N] to position [m]."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kp_m_per_n: float = Field(0.1, ge=0, le=1e3, description="proportional gain K_p [m/N]")
    ki_m_per_n_s: float = Field(4.0, ge=0, le=1e5, description="integral gain K_i [m/(N·s)]")


class ControllerSettings(BaseModel):
    """Everything needed to build one of the three controllers."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kind: ControllerKind = ControllerKind.TWO_DOF_MEC
    gains: PIGains = PIGains()
    nominal: NominalModel = NominalModel()

    @model_validator(mode="after")
    def _has_a_law(self) -> ControllerSettings:
        if self.kind is ControllerKind.FB and self.gains.kp_m_per_n == 0 and self.gains.ki_m_per_n_s == 0:
            raise ValueError("fb with kp_m_per_n = ki_m_per_n_s = 0 has no control law; give K_p or K_i")
        return self
