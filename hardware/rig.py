"""The `Rig` contract: what the console needs from any tensile rig, real or simulated.

A rig reads the cantilever force and the piezo position, takes a piezo position command, and
knows its limits. `open()` connects, `stop()` holds the piezo where it is (safe to call twice),
`rearm()` lets commands through again, `close()` disconnects; nothing happens in `__init__`.
All values are SI (N, m, s).

Some rigs can do more, each named by a small protocol of its own that the console checks with
`isinstance`: `Recovering` (resynchronise a link after a fault), `FibrilMount` (the twin: mount
a simulated fibril of a given geometry), `ClockPaced` (a rig whose own sample clock paces the
loop), and `LinkChecking` in `link_timing.py` (time the link at a loop rate).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict, Field


class RigError(RuntimeError):
    """A fault the rig reports (link lost, controller error, value out of range)."""


class RigLimits(BaseModel):
    """Hard limits of a rig."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    x_min_m: float = Field(0.0, description="lowest piezo position command [m]")
    x_max_m: float = Field(100e-6, description="highest piezo position command [m]")
    force_max_n: float = Field(20e-6, gt=0, description="largest force the sensor measures [N]")


@runtime_checkable
class Rig(Protocol):
    """A tensile rig: piezo actuator plus cantilever force sensor."""

    backend: str
    limits: RigLimits
    period_s: float
    virtual_time: bool
    """True when the rig's physics advance by one period per `command()` (the twin), so
    lateness of the loop cannot corrupt the result."""

    def open(self) -> None:
        """Connect and get ready to be read and commanded."""

    def read(self) -> tuple[float, float]:
        """(force [N], piezo position [m]) measured now."""

    def command(self, x_p_m: float) -> None:
        """Command the piezo to a position [m] (clamped to the travel limits)."""

    def stop(self) -> None:
        """Hold the piezo where it is; idempotent."""

    def rearm(self) -> None:
        """Take commands again after `stop()` (or a fault the rig latched); RigError if it cannot."""

    @property
    def held(self) -> bool:
        """True from `stop()` (or a latched fault) until `rearm()`: commands do not reach the piezo."""

    def close(self) -> None:
        """Release the rig; idempotent."""

    def describe(self) -> dict[str, Any]:
        """What a run stores about the rig it ran on (backend, limits, model or calibration)."""


@runtime_checkable
class Recovering(Protocol):
    """A rig whose link can be resynchronised after a fault (flush stale replies, identify, reopen)."""

    def recover(self) -> None:
        """Bring the link back to a known state; RigError saying why if it cannot."""


@runtime_checkable
class FibrilMount(Protocol):
    """A rig that can mount a fibril of a given geometry (the simulated twin)."""

    def mount(self, diameter_m: float, length_m: float) -> bool:
        """Mount a fibril of this geometry; True if mounted."""



@runtime_checkable
class ClockPaced(Protocol):
    """A rig whose `read()` waits for its own sample clock while `paced_by_hardware` is True (a DAQ in
    hardware-timed single point). That clock then paces the control loop: the loop does not sleep to
    host deadlines, reads once per tick, and takes each tick's lateness from `late_s`."""

    paced_by_hardware: bool
    late_s: float
    """Lateness of the last `read()` after the clock edge it waited for [s]."""

    def clock_counts(self) -> dict[str, int]:
        """The device's own counts so far: late reads, sample clocks missed, late writes."""
