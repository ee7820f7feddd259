"""Offline step experiments on the twin (paper Sec. IV): build twin, controller and program, run, measure.

`fibril simulate` and the console share this composition, so a figure the CLI prints is the
figure the console would report for the same settings. Everything here is SI; `run_document`
is the one place that converts to display units (µN, µN², µN·s) for JSON edges.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller import ControllerKind, ControllerSettings, Program, StepMetrics, build_controller, step, step_metrics
from hardware.sim import PaperPlant, SimulatedRig, TwinParams

from .closed_loop import ClosedLoop, StrainReference
from .fastsim import Engine, run
from .ticks import COL, DISPLAY_COLUMNS, Ring

DEFAULT_FIBRIL_LENGTH_M = 50e-6
"""Initial fibril length L0 used for the strain column of simulated runs [m] (typical gauge length)."""

PAPER_CASES: tuple[tuple[str, float], ...] = (("Case 1", 0.0), ("Case 2", 0.2))
"""The paper's two simulations (Sec. IV): no modeling error, and 20 % modeling error."""

CONTROLLER_LABELS = {
    ControllerKind.FB: "FB only",
    ControllerKind.TWO_DOF: "2-DOF w/o MEC",
    ControllerKind.TWO_DOF_MEC: "2-DOF w/ MEC",
}


class StepExperiment(BaseModel):
    """One force step on the twin: the paper's experiment with its knobs (SI units)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    controller: ControllerKind = ControllerKind.TWO_DOF_MEC
    model_error: float = Field(0.0, ge=-0.9, le=10.0, description="true fibril = nominal × (1 + model_error)")
    duration_s: float = Field(4.0, gt=0, le=3600, description="length of the test [s]")
    step_at_s: float = Field(2.0, gt=0, description="time of the force step [s]")
    step_n: float = Field(0.5e-6, ge=-20e-6, le=20e-6, description="size of the force step [N]")
    preload_n: float = Field(0.0, ge=0, le=20e-6, description="force held before the step; the paper's twin starts at rest there [N]")
    force_noise_n: float | None = Field(None, ge=0, le=1e-6, description="force sensor noise std [N]; None keeps the twin's default")
    seed: int = Field(0, ge=0, description="noise seed")
    twin: TwinParams = Field(TwinParams(), description="base twin; model_error, seed and force_noise_n above override it")
    settings: ControllerSettings = Field(ControllerSettings(), description="gains and nominal model; `controller` overrides its kind")
    fibril_length_m: float = Field(DEFAULT_FIBRIL_LENGTH_M, gt=0, description="L0 for the strain column [m]")
    engine: Engine = Field(
        "compiled", description="'compiled': the numba kernel of app.fastsim where it applies (else Python); "
        "'python': always ClosedLoop.tick. Both give the same rows"
    )

    @model_validator(mode="after")
    def _check_timing(self) -> StepExperiment:
        period = self.twin.period_s
        if self.step_at_s + 10 * period > self.duration_s + 1e-12:
            raise ValueError("the step must come at least 10 periods before the end of the test")
        return self

    def twin_params(self) -> TwinParams:
        """The twin this experiment runs on."""
        update: dict[str, Any] = {"model_error": self.model_error, "seed": self.seed}
        if self.force_noise_n is not None:
            update["sensors"] = self.twin.sensors.model_copy(update={"force_noise_n": self.force_noise_n})
        return self.twin.model_copy(update=update)

    def controller_settings(self) -> ControllerSettings:
        """The controller this experiment runs."""
        return self.settings.model_copy(update={"kind": self.controller})

    def program(self) -> Program:
        """Force command: hold the preload, step at `step_at_s`, hold to the end."""
        return step(self.preload_n, self.step_n, self.step_at_s, self.duration_s)


@dataclass(frozen=True)
class SimulationResult:
    """Every tick of one experiment (rows as in `app.ticks.COLUMNS`, SI) and its step metrics."""

    experiment: StepExperiment
    rows: NDArray[np.float64]
    metrics: StepMetrics

    def column(self, name: str) -> NDArray[np.float64]:
        """One named column of the tick rows."""
        return self.rows[:, COL[name]]


def rest_position_m(twin: TwinParams, force_n: float) -> float:
    """Piezo position where the twin is at rest holding `force_n`: cantilever and fibril springs in series [m]."""
    kf = twin.fibril.with_error(twin.model_error).kf_n_per_m
    return twin.slack_position_m + force_n * (1.0 / twin.kc_n_per_m + 1.0 / kf)


def build_loop(exp: StepExperiment) -> ClosedLoop:
    """Open a twin at rest at the preload and wire it to the controller and program (not started)."""
    twin = exp.twin_params()
    rig = SimulatedRig(twin)
    rig.open()
    # The paper's plant starts at rest at the preload; another fibril model starts slack and the
    # program's preload hold brings it there.
    if exp.preload_n > 0 and isinstance(rig.plant, PaperPlant):
        rig.plant.reset(rest_position_m(twin, exp.preload_n))
    lim = twin.limits
    ctrl = build_controller(exp.controller_settings(), twin.period_s, lim.x_min_m, lim.x_max_m)
    program = exp.program()
    n = int(round(program.duration_s / twin.period_s))
    strain = StrainReference(exp.fibril_length_m, exp.settings.nominal.kc_n_per_m)
    return ClosedLoop(rig, ctrl, program, Ring(max(n, 1)), strain)


def simulate(exp: StepExperiment) -> SimulationResult:
    """Run one experiment as fast as possible (by `exp.engine`) and measure its step response."""
    rows = run(build_loop(exp), exp.engine)
    t, f, r = rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["f_cmd_n"]]
    return SimulationResult(exp, rows, step_metrics(t, f, r, exp.step_at_s))


def simulate_all(base: StepExperiment, kinds: Iterable[ControllerKind]) -> list[SimulationResult]:
    """The same experiment for each controller kind."""
    return [simulate(base.model_copy(update={"controller": k})) for k in kinds]


def paper_cases(base: StepExperiment) -> list[tuple[str, list[SimulationResult]]]:
    """Case 1 and Case 2 of the paper (model error 0 and 0.2), all three controllers each."""
    return [
        (name, simulate_all(base.model_copy(update={"model_error": me}), ControllerKind))
        for name, me in PAPER_CASES
    ]


# -- display edge ------------------------------------------------------------------------------

def _scaled(value: float | None, scale: float) -> float | None:
    """value × scale as a plain float; None for a figure that does not exist (None or NaN)."""
    if value is None:
        return None
    v = float(value)
    return None if math.isnan(v) else v * scale


def metrics_document(m: StepMetrics) -> dict[str, Any]:
    """Step metrics in display units (µN, nN, µN², µN·s, s, ms, %); missing figures are None.

    overshoot and settling are the raw force against the command; `smoothed` the paper's figures
    on the 10 ms moving average, relative to the response's final value.
    """
    sm = m.smoothed
    return {
        "overshoot_uN": _scaled(m.overshoot_n, 1e6),
        "overshoot_pct": _scaled(m.overshoot_pct, 1.0),
        "rise_time_s": _scaled(m.rise_time_s, 1.0),
        "settling_time_s": _scaled(m.settling_time_s, 1.0),
        "settling_band_uN": _scaled(m.settling_band_n, 1e6),
        "noise_std_nN": _scaled(m.noise_std_n, 1e9),
        "steady_state_error_uN": _scaled(m.steady_state_error_n, 1e6),
        "smoothed": {
            "window_ms": _scaled(sm.window_s, 1e3),
            "overshoot_uN": _scaled(sm.overshoot_n, 1e6),
            "overshoot_pct": _scaled(sm.overshoot_pct, 1.0),
            "settling_time_2pct_s": _scaled(sm.settling_time_2pct_s, 1.0),
            "settling_time_5pct_s": _scaled(sm.settling_time_5pct_s, 1.0),
        },
        "transient": {
            "mean_abs_error_uN": _scaled(m.transient.mean_abs_error_n, 1e6),
            "variance_uN2": _scaled(m.transient.variance_n2, 1e12),
        },
        "steady": {
            "mean_abs_error_uN": _scaled(m.steady.mean_abs_error_n, 1e6),
            "variance_uN2": _scaled(m.steady.variance_n2, 1e12),
        },
        "iae_uN_s": _scaled(m.iae_n_s, 1e6),
    }


def run_document(result: SimulationResult) -> dict[str, Any]:
    """One entry of the `runs` list of `fibril simulate --json`."""
    exp = result.experiment
    return {"controller": exp.controller.value, "model_error": exp.model_error, "metrics": metrics_document(result.metrics)}


CSV_COLUMNS = tuple(c for c in DISPLAY_COLUMNS if c[0] != "late_us")
"""(CSV header, tick column, scale) of the tick export; every header names its unit."""


def write_csv(results: Sequence[SimulationResult], path: str | Path) -> int:
    """Write every tick of every result to `path` (one row per tick, display units); returns rows written."""
    n = 0
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["controller", "model_error", *(h for h, _, _ in CSV_COLUMNS)])
        for res in results:
            exp = res.experiment
            cols = [res.column(c) * s for _, c, s in CSV_COLUMNS]
            cols[0] = cols[0].astype(np.int64)
            lead = [exp.controller.value, repr(exp.model_error)]
            for row in zip(*(c.tolist() for c in cols)):
                w.writerow([*lead, *row])
                n += 1
    return n
