"""Parameters of the control law, as validated data with the paper's Table 1 defaults (SI units)."""

from __future__ import annotations

from enum import Enum
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class ControllerKind(str, Enum):
    """The three controllers the paper compares (Sec. IV), and the console's robust default."""

    FB = "fb"
    TWO_DOF = "2dof"
    TWO_DOF_MEC = "2dof-mec"
    AUTO = "auto"
    """Identification at the preload, then a Q-filtered MEC on the identified spring (`controller.robust`)."""

    @property
    def is_paper(self) -> bool:
        """One of the paper's three controllers (Sec. III), run exactly as the paper defines them."""
        return self is not ControllerKind.AUTO


class NominalModel(BaseModel):
    """Nominal cantilever and fibril model G_c^nom, G_f^nom (eq. 6–7)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kc_n_per_m: float = Field(5.0, gt=0, le=1e3, strict=True, description="cantilever spring constant K_c^nom [N/m]")
    kf_n_per_m: float = Field(0.33, gt=0, le=1e3, strict=True, description="fibril spring coefficient K_f^nom [N/m]")
    df_ns_per_m: float = Field(0.05, gt=0, le=1e3, strict=True, description="fibril damper coefficient D_f^nom [N·s/m]")
    mf_kg: float = Field(1e-5, gt=0, le=1.0, strict=True, description="fibril mass coefficient M_f^nom [kg] (0.01 g)")


class PIGains(BaseModel):
    """Feedback PI gains of C_FB = K_p + K_i/s (eq. 10), from force error [N] to position [m]."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kp_m_per_n: float = Field(0.1, ge=0, le=1e3, strict=True, description="proportional gain K_p [m/N]")
    ki_m_per_n_s: float = Field(4.0, ge=0, le=1e5, strict=True, description="integral gain K_i [m/(N·s)]")


class AutoTuning(BaseModel):
    """Tuning of the robust controller `auto` (`controller.robust`); gains are normalised by the identified stiffness.

    Before its probe the controller runs on `nominal` (the planner puts the stiffest fibril the
    sample can be there, so the loop is stable whatever the true stiffness); the probe then
    identifies the series stiffness and the piezo, and the loop goes on with those.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    q_bandwidth_hz: float = Field(30.0, gt=0, le=200, strict=True, description="bandwidth of the MEC's Q filter (disturbance observer) [Hz]")
    ki_per_s: float = Field(5.0, ge=0, le=500, strict=True, description="integral gain of the PI on the identified stiffness, K_i·k_s [1/s] (none on the prior)")
    kp: float = Field(0.0, ge=0, le=1.0, strict=True, description="proportional gain of the PI on the identified stiffness, K_p·k_s (dimensionless)")
    shaping_time_s: float = Field(1.5e-3, ge=0, le=0.5, strict=True, description="time constant τ of the command shaping 1/(τs + 1)³ [s]")
    piezo_bandwidth_hz: float = Field(150.0, gt=0, le=1e4, strict=True, description="piezo −3 dB bandwidth assumed before (or without) identification [Hz]")
    piezo_damping: float = Field(0.7, gt=0, le=5, strict=True, description="piezo damping ratio assumed before (or without) identification")
    stiffness_range: tuple[Annotated[float, Field(strict=True)], Annotated[float, Field(strict=True)]] = Field(
        (0.3, 3.0), description="true/identified stiffness ratios the tuned loop must hold (toe to linear region)"
    )
    probe: bool = Field(True, description="identify the plant at the preload before the test proper")
    probe_at_s: float | None = Field(None, ge=0, le=86400, strict=True, description="start of the probe from the start of the test [s] (None: the planner's choice)")
    probe_force_fraction: float = Field(0.1, gt=0, le=0.5, strict=True, description="largest force change of the probe, as a fraction of the force at the probe")
    probe_max_s: float = Field(0.2, ge=0.016, le=1.0, strict=True, description="longest the probe may take [s]")
    trust_rel_uncertainty: float = Field(0.05, gt=0, le=1.0, strict=True, description="largest relative standard uncertainty of the identified stiffness that is used")
    on_untrusted: Literal["prior", "refuse"] = Field(
        "prior", description="an untrusted identification: go on with the prior nominal (stable, slower) or end the run"
    )

    @model_validator(mode="after")
    def _range(self) -> AutoTuning:
        lo, hi = self.stiffness_range
        if not 0 < lo <= 1.0 <= hi <= 100:
            raise ValueError("stiffness_range must satisfy 0 < low ≤ 1 ≤ high ≤ 100")
        return self


class ControllerSettings(BaseModel):
    """Everything needed to build a controller: one of the paper's three, or `auto`."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kind: ControllerKind = ControllerKind.AUTO
    gains: PIGains = PIGains()
    nominal: NominalModel = NominalModel()
    auto: AutoTuning = AutoTuning()

    @model_validator(mode="after")
    def _has_a_law(self) -> ControllerSettings:
        if self.kind is ControllerKind.FB and self.gains.kp_m_per_n == 0 and self.gains.ki_m_per_n_s == 0:
            raise ValueError("fb with kp_m_per_n = ki_m_per_n_s = 0 has no control law; give K_p or K_i")
        return self
