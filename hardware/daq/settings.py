"""Settings of a rig on an NI-DAQmx card: one analog output to the piezo amplifier, two analog inputs."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class DaqSettings(BaseModel):
    """Device, channels, voltage ranges and timing of a DAQ rig."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    device: str = Field("Dev1", min_length=1, description="NI-DAQmx device name (NI MAX), e.g. Dev1")
    ao_command_channel: str = Field("ao0", min_length=1, description="analog output wired to the piezo amplifier input")
    ai_position_channel: str = Field("ai0", min_length=1, description="analog input wired to the piezo position monitor")
    ai_force_channel: str = Field("ai1", min_length=1, description="analog input wired to the force sensor output")
    ai_terminal: Literal["differential", "rse", "nrse", "pseudo_differential", "default"] = Field(
        "differential", description="analog input terminal configuration"
    )
    ai_min_v: float = Field(-10.0, ge=-10.0, le=10.0, description="lowest analog input voltage expected [V]")
    ai_max_v: float = Field(10.0, ge=-10.0, le=10.0, description="highest analog input voltage expected [V]")
    ao_min_v: float = Field(0.0, ge=-10.0, le=10.0, description="lowest voltage the amplifier input may get [V]")
    ao_max_v: float = Field(10.0, ge=-10.0, le=10.0, description="highest voltage the amplifier input may get [V]")
    period_s: float = Field(1e-3, ge=1e-4, le=0.1, description="control loop period = sample clock period [s]")
    timing: Literal["auto", "hw_single_point", "on_demand"] = Field(
        "auto",
        description="hw_single_point: the DAQ sample clock paces the loop; on_demand: software timed; "
        "auto: hardware timed where the device supports it",
    )
    timeout_s: float = Field(1.0, gt=0, le=30, description="longest wait for a sample [s]")
    link_budget: float = Field(0.5, gt=0, le=1, description="share of the period on-demand I/O may take (p99)")
    check_ticks: int = Field(200, ge=10, le=100_000, description="ticks measured by check_link()")
    force_max_n: float = Field(20e-6, gt=0, description="largest force the sensor measures [N]")

    @model_validator(mode="after")
    def _check(self) -> DaqSettings:
        if not self.ai_min_v < self.ai_max_v:
            raise ValueError("ai_min_v must be below ai_max_v")
        if not self.ao_min_v < self.ao_max_v:
            raise ValueError("ao_min_v must be below ao_max_v")
        return self

    def channel(self, name: str) -> str:
        """Physical channel name, e.g. Dev1/ai0."""
        return f"{self.device}/{name}"
