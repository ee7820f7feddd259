"""The simulated twin: a physical model of the rig behind the same `Rig` contract as hardware.

Physics advance by exactly one period per `command()` (virtual time), so a late tick of the
loop never corrupts a simulated result. The sensors add Gaussian noise and ADC quantisation;
the piezo command is clamped to its travel. Deterministic for a given seed.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..rig import RigLimits
from .fibril_plant import FibrilPlant, RealisticFibrilParams
from .paper_plant import LinearFibrilParams, PaperPlant, PiezoParams

NOISE_BLOCK = 1024
"""The twin draws its sensor noise in blocks of this many (force, position) pairs."""


class SensorParams(BaseModel):
    """Force and position sensors: white Gaussian noise, then uniform ADC quantisation."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    force_noise_n: float = Field(3e-9, ge=0, le=1e-6, description="force noise standard deviation [N]")
    force_lsb_n: float = Field(0.5e-9, ge=0, le=1e-6, description="force ADC step [N] (0 = none)")
    position_noise_m: float = Field(0.3e-9, ge=0, le=1e-6, description="piezo position noise standard deviation [m]")
    position_lsb_m: float = Field(100e-6 / 2**18, ge=0, le=1e-6, description="position ADC step [m] (0 = none)")


class TwinParams(BaseModel):
    """Everything that defines the twin (stored in each run's rig snapshot)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    period_s: float = Field(1e-3, gt=0, le=0.1, description="physics step = loop period [s]")
    kc_n_per_m: float = Field(5.0, gt=0, le=1e3, description="true cantilever spring constant [N/m]")
    piezo: PiezoParams = PiezoParams()
    fibril: LinearFibrilParams = LinearFibrilParams()
    fibril_model: Literal["paper", "realistic"] = Field(
        "paper", description="fibril model: the paper's linear eq. 3 + eq. 19 (`fibril`) or the realistic one (`realistic`)"
    )
    realistic: RealisticFibrilParams = Field(
        RealisticFibrilParams(), description="realistic fibril (sample diameter and length included), used when fibril_model is 'realistic'"
    )
    model_error: float = Field(0.0, ge=-0.9, le=10.0, description="true fibril = fibril × (1 + model_error)")
    sensors: SensorParams = SensorParams()
    limits: RigLimits = RigLimits()
    slack_position_m: float = Field(10e-6, ge=0, le=100e-6, description="piezo position where the fibril is just taut [m]")
    seed: int = Field(0, ge=0, description="noise seed")


class Plant(Protocol):
    """True mechanical state of a simulated rig."""

    @property
    def x_p_m(self) -> float: ...

    @property
    def force_n(self) -> float: ...

    def reset(self, x_p_m: float) -> None: ...

    def advance(self, command_m: float) -> None: ...


_floor = math.floor


class SimulatedRig:
    """The twin: paper plant (or another `Plant`), noisy quantised sensors, travel limits."""

    backend = "sim"
    virtual_time = True

    def __init__(self, params: TwinParams | None = None, plant: Plant | None = None) -> None:
        self.params = params or TwinParams()
        self.limits = self.params.limits
        self.period_s = self.params.period_s
        self._plant_override = plant
        self.plant: Plant | None = None
        self._opened = False
        self._held = False
        self._last_command = 0.0
        self.ticks = 0

    # -- Rig contract ---------------------------------------------------------------------
    def open(self) -> None:
        """Build the plant at rest at the slack position and seed the noise."""
        p = self.params
        if self._plant_override is not None:
            self.plant = self._plant_override
        elif p.fibril_model == "realistic":
            self.plant = FibrilPlant(
                p.piezo, p.realistic.with_error(p.model_error), p.kc_n_per_m, p.period_s, p.slack_position_m
            )
        else:
            self.plant = PaperPlant(
                p.piezo, p.fibril.with_error(p.model_error), p.kc_n_per_m, p.period_s, p.slack_position_m
            )
        self.plant.reset(p.slack_position_m)
        self._rng = np.random.default_rng(p.seed)
        self._noise = np.empty((2, NOISE_BLOCK))
        self._refill()
        # Plain floats for the per-tick path (pydantic attribute access costs more).
        self._force_lsb = p.sensors.force_lsb_n
        self._position_lsb = p.sensors.position_lsb_m
        self._x_min = self.limits.x_min_m
        self._x_max = self.limits.x_max_m
        self._last_command = self.plant.x_p_m
        self._held = False
        self._opened = True
        self.ticks = 0

    def _refill(self) -> None:
        self._rng.standard_normal(out=self._noise)
        s = self.params.sensors
        self._fn = (self._noise[0] * s.force_noise_n).tolist()
        self._xn = (self._noise[1] * s.position_noise_m).tolist()
        self._ni = 0

    def read(self) -> tuple[float, float]:
        """Measured (force [N], piezo position [m]) of the present state."""
        plant = self.plant
        if plant is None:
            raise RuntimeError("rig not open")
        i = self._ni
        if i >= NOISE_BLOCK:
            self._refill()
            i = 0
        self._ni = i + 1
        # Noise, then ADC quantisation: round to the nearest step (none when the step is 0).
        f = plant.force_n + self._fn[i]
        lsb = self._force_lsb
        if lsb > 0:
            f = _floor(f / lsb + 0.5) * lsb
        x = plant.x_p_m + self._xn[i]
        lsb = self._position_lsb
        if lsb > 0:
            x = _floor(x / lsb + 0.5) * lsb
        return f, x

    def command(self, x_p_m: float) -> None:
        """Hold x_p_m (clamped to the travel; ignored while stopped) for one period."""
        plant = self.plant
        if plant is None:
            raise RuntimeError("rig not open")
        if self._held or x_p_m != x_p_m:  # NaN never reaches the piezo
            x_p_m = self._last_command
        elif x_p_m < self._x_min:
            x_p_m = self._x_min
        elif x_p_m > self._x_max:
            x_p_m = self._x_max
        self._last_command = x_p_m
        plant.advance(x_p_m)
        self.ticks += 1

    def stop(self) -> None:
        """Hold the piezo at its last command from now on (until `rearm()`)."""
        self._held = True

    def rearm(self) -> None:
        """Accept commands again after `stop()`."""
        self._held = False

    @property
    def held(self) -> bool:
        return self._held

    def close(self) -> None:
        self._held = True
        self._opened = False

    def describe(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "kc_n_per_m": self.params.kc_n_per_m,
            "limits": self.limits.model_dump(mode="json"),
            "twin": self.params.model_dump(mode="json"),
        }

    # -- twin extras ----------------------------------------------------------------------
    def mount(self, diameter_m: float, length_m: float) -> bool:
        """Mount a new fibril of this geometry, taut at zero force at the present piezo position.

        Only the realistic fibril model has a geometry; returns False (and changes nothing) for
        the paper's model or when a fibril of this geometry is already mounted.
        """
        p = self.params
        if p.fibril_model != "realistic" or self.plant is None:
            return False
        if (p.realistic.diameter_m, p.realistic.length_m) == (diameter_m, length_m):
            return False
        x = self.plant.x_p_m
        realistic = p.realistic.model_copy(update={"diameter_m": diameter_m, "length_m": length_m})
        self.params = p.model_copy(update={"realistic": realistic, "slack_position_m": x})
        plant = FibrilPlant(p.piezo, realistic.with_error(p.model_error), p.kc_n_per_m, p.period_s, x)
        plant.reset(x)
        self.plant = plant  # one assignment: the loop's next tick reads the new fibril
        self._last_command = x
        return True

    @property
    def true_force_n(self) -> float:
        """Force without sensor noise (for tests and the 3D view)."""
        assert self.plant is not None
        return self.plant.force_n

    @property
    def true_position_m(self) -> float:
        assert self.plant is not None
        return self.plant.x_p_m


def sample_twin_params(
    diameter_m: float, length_m: float, base: TwinParams | None = None, **fibril: Any
) -> TwinParams:
    """Twin parameters with the realistic fibril of a sample's diameter and length [m] (other fibril fields by keyword)."""
    base = base or TwinParams()
    realistic = base.realistic.model_copy(update={"diameter_m": diameter_m, "length_m": length_m, **fibril})
    realistic = RealisticFibrilParams.model_validate(realistic.model_dump())
    return base.model_copy(update={"fibril_model": "realistic", "realistic": realistic})
