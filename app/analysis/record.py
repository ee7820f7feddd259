"""The results document of a run, as stored with it and answered by the API (SI units).

One source for every figure: the whole-record figures here (peaks, the end, the force error), the
analysis by kind (`analysis`: step metrics and strain, creep compliance and fits, DMA moduli, a
ramp's stress–strain figures, each with its `version`; the rupture point of a run that ended
ruptured), and what the loop reported when it stopped the run. Records stored before
`RESULTS_VERSION` 3 also carry their own copies of the step and creep figures (`step`, `creep`),
and before 4 the rupture point beside the analysis (`rupture`); they are read back as they are.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

RESULTS_VERSION = "4"
"""4: the rupture point lives only in `analysis.rupture` (3 and before: in `rupture`, beside it).
3: the step and creep figures live only in `analysis` (2 and before: also in `step`, `creep`)."""


class RunResults(BaseModel):
    """What a finished run's record gives, whatever its kind."""

    model_config = ConfigDict(extra="allow")

    version: str = Field("2", description="results version (records without one are version 2)")
    max_force_n: float | None = Field(None, description="largest force of the record [N]")
    max_strain: float | None = Field(None, description="largest strain of the record")
    final_force_n: float | None = Field(None, description="mean force over the last 1 % of the record [N]")
    final_strain: float | None = Field(None, description="mean strain over the last 1 % of the record")
    force_error_rms_n: float | None = Field(None, description="RMS of command − force over the record [N]")
    analysis: dict[str, Any] | None = Field(
        None, description="the analysis by kind with its version, or {error: why there is none}")
    controller: dict[str, Any] | None = Field(None, description="the controller's report at the end (auto: the identification)")
    rupture: dict[str, Any] | None = Field(
        None, description="records before version 4: where a rupture was detected (now `analysis.rupture`)")
    stop: dict[str, Any] | None = Field(None, description="the tick and readings where a limit, e-stop or fault stopped the run")

    def step_metrics(self) -> dict[str, Any] | None:
        """The step's force metrics (`controller.StepMetrics` as a dict), from the analysis or an older record's copy."""
        a = self.analysis or {}
        metrics = a.get("metrics")
        if isinstance(metrics, dict):
            return metrics
        old = (self.model_extra or {}).get("step")
        return old if isinstance(old, dict) else None

    def rupture_point(self) -> dict[str, Any] | None:
        """The break of a run that ended ruptured (force_n, strain, t_s, …), from the analysis or an older record's copy."""
        a = self.analysis or {}
        point = a.get("rupture")
        if isinstance(point, dict):
            return point
        return self.rupture if isinstance(self.rupture, dict) else None

    def creep_hold(self) -> tuple[float, float] | None:
        """(mean force of the hold [N], strain at its end), from the analysis or an older record's copy."""
        a = self.analysis or {}
        if a.get("hold_force_mean_n") is not None and a.get("strain_at_hold_end") is not None:
            return float(a["hold_force_mean_n"]), float(a["strain_at_hold_end"])
        old = (self.model_extra or {}).get("creep")
        if isinstance(old, dict) and old.get("hold_force_mean_n") is not None:
            return float(old["hold_force_mean_n"]), float(old["strain_hold_end"])
        return None


def _finite(v: float) -> float | None:
    return v if np.isfinite(v) else None


def record_figures(f_n: NDArray[np.float64], strain: NDArray[np.float64], f_cmd_n: NDArray[np.float64]) -> RunResults:
    """The whole-record figures of a run's ticks (empty record: none)."""
    if f_n.size == 0:
        return RunResults(version=RESULTS_VERSION)
    tail = max(1, f_n.size // 100)
    return RunResults(
        version=RESULTS_VERSION,
        max_force_n=_finite(float(np.max(f_n))), max_strain=_finite(float(np.max(strain))),
        final_force_n=_finite(float(np.mean(f_n[-tail:]))), final_strain=_finite(float(np.mean(strain[-tail:]))),
        force_error_rms_n=_finite(float(np.sqrt(np.mean((f_cmd_n - f_n) ** 2)))),
    )
