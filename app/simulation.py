"""Offline step experiments on the twin (paper Sec. IV): build twin, controller and program, run, measure.

`fibril simulate` and the console share this composition, so a figure the CLI prints is the
figure the console would report for the same settings. Everything here is SI; `run_document`
is the one place that converts to display units (µN, µN², µN·s) for JSON edges.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller import (
    ControllerKind,
    ControllerSettings,
    NominalModel,
    Program,
    StepMetrics,
    build_controller,
    step,
    step_metrics,
)
from controller.stability import sample_nominal
from hardware.sim import PaperPlant, SimulatedRig, TwinParams
from hardware.sim.fibril_plant import FibrilPlant, RealisticFibrilParams
from hardware.sim.twin import SensorParams

from .control_plan import MODULUS_RANGE_PA, identified_nominal, prior_settings, with_probe
from .fastsim import Engine, run
from .loop import COL, DISPLAY_COLUMNS, ClosedLoop, Ring, StrainReference
from .units import MPA_PER_PA, MS_PER_S, NM_PER_M, NN_PER_N, UM_PER_M, UN2_PER_N2, UN_PER_N, figure

DEFAULT_FIBRIL_LENGTH_M = 50e-6
"""Initial fibril length L0 used for the strain column of simulated runs [m] (typical gauge length)."""

PAPER_CASES: tuple[tuple[str, float], ...] = (("Case 1", 0.0), ("Case 2", 0.2))
"""The paper's two simulations (Sec. IV): no modeling error, and 20 % modeling error."""

PAPER_KINDS: tuple[ControllerKind, ...] = tuple(k for k in ControllerKind if k.is_paper)
"""The paper's three controllers (Sec. IV), in its order."""

CONTROLLER_LABELS = {
    ControllerKind.FB: "FB only",
    ControllerKind.TWO_DOF: "2-DOF w/o MEC",
    ControllerKind.TWO_DOF_MEC: "2-DOF w/ MEC",
    ControllerKind.AUTO: "auto (robust)",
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
    """Every tick of one experiment (rows as in `app.loop.COLUMNS`, SI) and its step metrics."""

    experiment: StepExperiment
    rows: NDArray[np.float64]
    metrics: StepMetrics
    controller_report: dict[str, Any] | None = None
    """`auto`'s account of the run (nominal in use, identification), SI; None for the paper's controllers."""

    def column(self, name: str) -> NDArray[np.float64]:
        """One named column of the tick rows."""
        return self.rows[:, COL[name]]


def rest_position_m(twin: TwinParams, force_n: float) -> float:
    """Piezo position where the twin is at rest holding `force_n`: cantilever and fibril springs in series [m]."""
    kf = twin.fibril.with_error(twin.model_error).kf_n_per_m
    return twin.slack_position_m + force_n * (1.0 / twin.kc_n_per_m + 1.0 / kf)


def build_loop(exp: StepExperiment) -> ClosedLoop:
    """Open a twin at rest at the preload and wire it to the controller and program (not started).

    Both fibril models start at rest holding the preload (the realistic one as a virgin fibril
    loaded at once, with no creep yet). `auto` probes inside the preload hold (`with_probe`).
    """
    twin = exp.twin_params()
    rig = SimulatedRig(twin)
    rig.open()
    if exp.preload_n > 0 and isinstance(rig.plant, PaperPlant):
        rig.plant.reset(rest_position_m(twin, exp.preload_n))
    elif exp.preload_n > 0 and isinstance(rig.plant, FibrilPlant):
        rig.plant.reset(rig.plant.rest_position_m(exp.preload_n))
    lim = twin.limits
    program = exp.program()
    settings = with_probe(exp.controller_settings(), program)
    ctrl = build_controller(settings, twin.period_s, lim.x_min_m, lim.x_max_m)
    n = int(round(program.duration_s / twin.period_s))
    strain = StrainReference(exp.fibril_length_m, exp.settings.nominal.kc_n_per_m)
    return ClosedLoop(rig, ctrl, program, Ring(max(n, 1)), strain)


REFERENCE_MODULUS_PA = 300e6
"""E_lin of the twin's default fibril; `fibril_twin` scales stresses and viscosities by E_lin over this."""

Nominal = Literal["paper", "sample", "identified"]
"""Where a paper controller's nominal fibril comes from: Table 1, the sample's geometry at a modulus, or a probe."""


def fibril_twin(diameter_m: float, length_m: float, modulus_pa: float, kc_n_per_m: float,
                base: TwinParams | None = None, noise: bool = True) -> TwinParams:
    """The realistic twin with this geometry, linear modulus and (true) cantilever.

    The fibril's stresses (yield, rupture) and viscosities scale with E_lin/300 MPa, so its strains
    (end of the toe 3 %, yield near 22 %, rupture at 35 %) and time constants stay those of the
    default fibril whatever its modulus. `noise=False` turns every sensor's noise and ADC off.
    """
    base = base or TwinParams()
    g = modulus_pa / REFERENCE_MODULUS_PA
    d = RealisticFibrilParams()
    fib = base.realistic.model_copy(update={
        "diameter_m": diameter_m, "length_m": length_m, "modulus_lin_pa": modulus_pa,
        "yield_stress_pa": None if d.yield_stress_pa is None else d.yield_stress_pa * g,
        "failure_stress_pa": None if d.failure_stress_pa is None else d.failure_stress_pa * g,
        "flow_viscosity_pa_s": None if d.flow_viscosity_pa_s is None else d.flow_viscosity_pa_s * g,
        "slip_viscosity_pa_s": d.slip_viscosity_pa_s * g,
    })
    sensors = base.sensors if noise else SensorParams(force_noise_n=0, force_lsb_n=0, position_noise_m=0, position_lsb_m=0)
    return base.model_copy(update={"fibril_model": "realistic", "realistic": RealisticFibrilParams.model_validate(fib.model_dump()),
                                   "kc_n_per_m": kc_n_per_m, "sensors": sensors})


def toe_end_force_n(twin: TwinParams) -> float:
    """Force at the end of the realistic fibril's toe, σ*·A [N]."""
    return twin.realistic.toe_end_stress_pa * twin.realistic.area_m2


def strain_step_force_n(twin: TwinParams, strain: float) -> float:
    """Force increment of a strain step in the linear region, E_lin·A·Δε [N]."""
    return twin.realistic.modulus_lin_pa * twin.realistic.area_m2 * strain


def fibril_experiment(
    controller: ControllerKind,
    twin: TwinParams,
    *,
    nominal: Nominal = "sample",
    sample_modulus_pa: float = REFERENCE_MODULUS_PA,
    modulus_max_pa: float = MODULUS_RANGE_PA[1],
    preload_n: float | None = None,
    step_n: float | None = None,
    step_at_s: float = 0.5,
    duration_s: float = 1.5,
    seed: int = 0,
    engine: Engine = "compiled",
) -> StepExperiment:
    """A step on the realistic twin, with the controller's nominal planned as the console plans it.

    Defaults: preload at the end of the toe, a step of 2 % strain. `auto` takes its prior from the
    sample's geometry at `modulus_max_pa` and identifies the rest; a paper controller takes
    `nominal`: Table 1 ("paper"), the geometry at `sample_modulus_pa` ("sample"), or what
    `auto`'s probe finds on this very twin ("identified", see `identified_fibril_nominal`).
    """
    fib = twin.realistic
    kc = twin.kc_n_per_m
    base = ControllerSettings(kind=controller)
    if controller is ControllerKind.AUTO:
        settings = prior_settings(base, fib.diameter_m, fib.length_m, kc, modulus_max_pa)
    elif nominal == "paper":
        settings = base
    elif nominal == "sample":
        settings = base.model_copy(update={"nominal": sample_nominal(fib.diameter_m, fib.length_m, sample_modulus_pa, kc_n_per_m=kc)})
    else:
        settings = base.model_copy(update={"nominal": identified_fibril_nominal(twin, preload_n, step_at_s, seed, modulus_max_pa)})
    return StepExperiment(
        controller=controller, twin=twin, settings=settings, seed=seed, engine=engine,
        preload_n=toe_end_force_n(twin) if preload_n is None else preload_n,
        step_n=strain_step_force_n(twin, 0.02) if step_n is None else step_n,
        step_at_s=step_at_s, duration_s=duration_s, fibril_length_m=fib.length_m,
    )


def identified_fibril_nominal(twin: TwinParams, preload_n: float | None, step_at_s: float, seed: int,
                              modulus_max_pa: float = MODULUS_RANGE_PA[1]) -> NominalModel:
    """The nominal `auto`'s probe identifies on this twin at the preload (its K_f; the lower bound if unresolved).

    An untrusted probe falls back to the sample's geometry at `modulus_max_pa`, as `auto` does.
    """
    probe_exp = fibril_experiment(ControllerKind.AUTO, twin, preload_n=preload_n, step_n=0.0, step_at_s=step_at_s,
                                  duration_s=step_at_s + 0.011, seed=seed, modulus_max_pa=modulus_max_pa)
    loop = build_loop(probe_exp)
    run(loop, "python")
    ctrl = loop.controller
    ident = getattr(ctrl, "identification", None)
    fallback = probe_exp.settings.nominal
    if ident is None or not ident.trusted:
        return fallback
    kf = ident.fibril_stiffness_n_per_m or ident.fibril_stiffness_min_n_per_m
    return fallback if not kf else identified_nominal(twin.kc_n_per_m, kf)


def simulate(exp: StepExperiment) -> SimulationResult:
    """Run one experiment as fast as possible (by `exp.engine`) and measure its step response.

    The settling band uses the twin's own force noise σ (known here, estimated on a real rig).
    """
    loop = build_loop(exp)
    rows = run(loop, exp.engine)
    t, f, r = rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["f_cmd_n"]]
    noise = exp.twin_params().sensors.force_noise_n
    return SimulationResult(exp, rows, step_metrics(t, f, r, exp.step_at_s, noise_std_n=noise), loop.controller.report())


def simulate_all(base: StepExperiment, kinds: Iterable[ControllerKind]) -> list[SimulationResult]:
    """The same experiment for each controller kind."""
    return [simulate(base.model_copy(update={"controller": k})) for k in kinds]


def paper_cases(base: StepExperiment) -> list[tuple[str, list[SimulationResult]]]:
    """Case 1 and Case 2 of the paper (model error 0 and 0.2), all three controllers each."""
    return [
        (name, simulate_all(base.model_copy(update={"model_error": me}), PAPER_KINDS))
        for name, me in PAPER_CASES
    ]


# -- display edge ------------------------------------------------------------------------------

def metrics_document(m: StepMetrics) -> dict[str, Any]:
    """Step metrics in display units (µN, nN, µN², µN·s, s, ms, %); missing figures are None.

    overshoot and settling are the raw force against the command; `smoothed` the paper's figures
    on the 10 ms moving average, relative to the response's final value.
    """
    sm = m.smoothed
    return {
        "overshoot_uN": figure(m.overshoot_n, UN_PER_N),
        "overshoot_pct": figure(m.overshoot_pct),
        "rise_time_s": figure(m.rise_time_s),
        "settling_time_s": figure(m.settling_time_s),
        "settling_band_uN": figure(m.settling_band_n, UN_PER_N),
        "noise_std_nN": figure(m.noise_std_n, NN_PER_N),
        "steady_state_error_uN": figure(m.steady_state_error_n, UN_PER_N),
        "smoothed": {
            "window_ms": figure(sm.window_s, MS_PER_S),
            "overshoot_uN": figure(sm.overshoot_n, UN_PER_N),
            "overshoot_pct": figure(sm.overshoot_pct),
            "settling_time_2pct_s": figure(sm.settling_time_2pct_s),
            "settling_time_5pct_s": figure(sm.settling_time_5pct_s),
        },
        "transient": {
            "mean_abs_error_uN": figure(m.transient.mean_abs_error_n, UN_PER_N),
            "variance_uN2": figure(m.transient.variance_n2, UN2_PER_N2),
        },
        "steady": {
            "mean_abs_error_uN": figure(m.steady.mean_abs_error_n, UN_PER_N),
            "variance_uN2": figure(m.steady.variance_n2, UN2_PER_N2),
        },
        "iae_uN_s": figure(m.iae_n_s, UN_PER_N),
    }


def run_document(result: SimulationResult) -> dict[str, Any]:
    """One entry of the `runs` list of `fibril simulate --json`."""
    exp = result.experiment
    doc: dict[str, Any] = {"controller": exp.controller.value, "model_error": exp.model_error,
                           "metrics": metrics_document(result.metrics)}
    twin = exp.twin_params()
    if twin.fibril_model == "realistic":
        fib = twin.realistic
        doc["fibril"] = {"diameter_nm": fib.diameter_m * NM_PER_M, "length_um": fib.length_m * UM_PER_M,
                         "modulus_MPa": fib.modulus_lin_pa * MPA_PER_PA, "kc_N_per_m": twin.kc_n_per_m,
                         "preload_uN": exp.preload_n * UN_PER_N, "step_uN": exp.step_n * UN_PER_N}
    if result.controller_report is not None:
        doc["identification"] = identification_document(result.controller_report)
    return doc


def identification_document(report: dict[str, Any]) -> dict[str, Any]:
    """`auto`'s report in display units (N/m stay N/m; nN, Hz, µm) for JSON edges."""
    ident = report.get("identification") or {}
    out: dict[str, Any] = {"phase": report.get("phase"), "series_stiffness_in_use_N_per_m": report.get("series_stiffness_in_use_n_per_m"),
                           "prior_series_stiffness_N_per_m": report.get("prior_series_stiffness_n_per_m")}
    if ident:
        out.update({
            "trusted": ident["trusted"], "reason": ident["reason"] or None,
            "series_stiffness_N_per_m": ident["series_stiffness_n_per_m"],
            "series_stiffness_sd_N_per_m": ident["series_stiffness_sd_n_per_m"],
            "fibril_stiffness_N_per_m": ident["fibril_stiffness_n_per_m"],
            "fibril_stiffness_sd_N_per_m": ident["fibril_stiffness_sd_n_per_m"],
            "fibril_stiffness_min_N_per_m": ident["fibril_stiffness_min_n_per_m"],
            "fibril_damping_N_s_per_m": ident["fibril_damping_ns_per_m"],
            "fibril_damping_sd_N_s_per_m": ident["fibril_damping_sd_ns_per_m"],
            "piezo_bandwidth_Hz": ident["piezo_bandwidth_hz"], "piezo_bandwidth_sd_Hz": ident["piezo_bandwidth_sd_hz"],
            "piezo_damping": ident["piezo_damping"], "piezo_trusted": ident["piezo_trusted"],
            "probe_ticks": ident["probe_ticks"], "probe_force_peak_nN": figure(ident["probe_force_peak_n"], NN_PER_N),
            "force_at_probe_nN": figure(ident["force_at_probe_n"], NN_PER_N),
        })
    return out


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
