"""API schemas: display units at this edge (µm, nm, µN), named in every field."""

from __future__ import annotations

from datetime import date, datetime, timezone
from enum import Enum
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, StrictBool, model_validator

from controller import ControllerSettings
from hardware import Calibration

from ..analysis import RunResults
from ..protocols import Protocol
from ..storage.models import CalibrationRecord, Run, RunQueue, Sample, SavedProtocol
from ..text import FreeText, Line
from ..units import (
    MJ_PER_M3_PER_J_PER_M3, MPA_PER_PA, MS_PER_S, NM_PER_M, PCT_PER_FRACTION, UM_PER_M, UN_PER_N, display, scaled,
)
from .problems import DB_ID_MAX


def _utc(v: datetime) -> datetime:
    # SQLite hands back naive datetimes; every stored time is UTC.
    return v if v.tzinfo is not None else v.replace(tzinfo=timezone.utc)


UtcDatetime = Annotated[datetime, AfterValidator(_utc)]
DbId = Annotated[int, Field(strict=True, ge=1, le=DB_ID_MAX)]
"""An id in a request body: a JSON integer (not a boolean, not 1.0, not "1")."""

class DiameterMethod(str, Enum):
    """How a fibril's diameter was measured."""

    afm = "AFM"
    sem = "SEM"
    tem = "TEM"
    optical = "optical"
    other = "other"


_Label = Field(min_length=1, max_length=200, description="unique label of the fibril sample")


class SampleBase(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    species: Line | None = Field(None, max_length=200, description="species, e.g. mouse")
    tissue: Line | None = Field(None, max_length=200, description="source tissue, e.g. tail tendon")
    donor_age: Line | None = Field(None, max_length=100, description="donor age as recorded, e.g. '14 months'")
    diameter_nm: float | None = Field(None, ge=1, le=100_000, strict=True, description="fibril diameter [nm] (1 nm to 100 µm)")
    diameter_u_nm: float | None = Field(None, ge=0, le=100_000, strict=True, description="standard uncertainty of the "
                                        "diameter [nm] (one standard deviation; it must be less than the diameter)")
    diameter_method: DiameterMethod | None = Field(None, description="how the diameter was measured (AFM, SEM, TEM, "
                                                   "optical, other)")
    length_um: float | None = Field(None, ge=1, le=100_000, strict=True, description="initial length measured under the microscope [µm] (1 µm to 10 cm)")
    notes: FreeText | None = Field(None, max_length=20_000, description="free notes")


class SampleCreate(SampleBase):
    label: Line = _Label


class SampleUpdate(SampleBase):
    label: Line | None = Field(None, min_length=1, max_length=200, description="new unique label")
    ruptured: StrictBool | None = Field(None, description="false: clear the rupture mark (the operator judged the fibril "
                                  "intact); true: mark it ruptured by hand")


class RunSummary(BaseModel):
    id: int
    kind: str
    status: str
    rig_name: str | None = Field(None, description="the rig it ran on (FIBRIL_RIG_NAME of its console)")
    outcome: str | None
    controller_kind: str
    created_at: UtcDatetime
    ended_at: UtcDatetime | None
    stored_ticks: int
    key_results: dict[str, Any] = Field(description="headline figures in display units")


class SampleRead(BaseModel):
    """A stored sample as it is (no input bounds: the database may hold what older versions or other rigs wrote)."""

    id: int
    label: str
    species: str | None = Field(None, description="species, e.g. mouse")
    tissue: str | None = Field(None, description="source tissue, e.g. tail tendon")
    donor_age: str | None = Field(None, description="donor age as recorded")
    diameter_nm: float | None = Field(None, description="fibril diameter [nm]")
    diameter_u_nm: float | None = Field(None, description="standard uncertainty of the diameter [nm] (null: not stated)")
    diameter_method: str | None = Field(None, description="how the diameter was measured (AFM, SEM, TEM, optical, other)")
    length_um: float | None = Field(None, description="initial length measured under the microscope [µm]")
    notes: str | None = Field(None, description="free notes")
    ruptured: bool = Field(False, description="the fibril is marked ruptured: runs on it are refused unless they say "
                           "allow_ruptured")
    ruptured_at: UtcDatetime | None = Field(None, description="when it was marked ruptured")
    ruptured_run_id: int | None = Field(None, description="the run that ended ruptured on it (null: marked by hand)")
    slack_x_p_um: float | None = Field(None, description="piezo position where find slack found the fibril just taut "
                                       "[µm]; runs on the sample measure strain from here")
    slack_length_um: float | None = Field(None, description="the fibril's length L0 at that position [µm]")
    slack_uncertainty_um: float | None = Field(None, description="uncertainty of both [µm]")
    slack_found_at: UtcDatetime | None = None
    created_at: UtcDatetime
    updated_at: UtcDatetime
    run_count: int = 0

    @classmethod
    def of(cls, s: Sample, run_count: int = 0) -> SampleRead:
        return cls(
            id=s.id, label=s.label, species=s.species, tissue=s.tissue, donor_age=s.donor_age,
            diameter_nm=display(s.diameter_m, NM_PER_M), diameter_u_nm=display(s.diameter_uncertainty_m, NM_PER_M),
            diameter_method=s.diameter_method, length_um=display(s.length_m, UM_PER_M), notes=s.notes,
            ruptured=s.ruptured_at is not None, ruptured_at=s.ruptured_at,
            ruptured_run_id=s.ruptured_run_id, slack_x_p_um=display(s.slack_x_p_m, UM_PER_M),
            slack_length_um=display(s.slack_length_m, UM_PER_M), slack_uncertainty_um=display(s.slack_length_sd_m, UM_PER_M),
            slack_found_at=s.slack_found_at, created_at=s.created_at, updated_at=s.updated_at, run_count=run_count,
        )


class SampleDetail(SampleRead):
    runs: list[RunSummary]


class ProtocolCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: Line = Field(min_length=1, max_length=200, description="unique template name")
    protocol: Protocol


class ProtocolRead(BaseModel):
    id: int
    name: str
    kind: str
    protocol: dict[str, Any]
    created_at: UtcDatetime

    @classmethod
    def of(cls, p: SavedProtocol) -> ProtocolRead:
        return cls(id=p.id, name=p.name, kind=p.kind, protocol=p.document, created_at=p.created_at)


class RunCreate(BaseModel):
    """Start a run: a sample, a protocol (inline or saved) and a controller."""

    model_config = ConfigDict(extra="forbid")

    sample_id: DbId
    protocol: Protocol | None = None
    protocol_id: DbId | None = None
    controller: ControllerSettings = ControllerSettings()
    allow_ruptured: StrictBool = Field(False, description="start even if the sample is marked ruptured (stored with the run)")


class RunEventRead(BaseModel):
    seq: int | None
    kind: str
    message: str
    data: dict[str, Any] | None
    created_at: UtcDatetime


class RunRead(BaseModel):
    id: int
    sample_id: int
    kind: str
    status: str
    rig_name: str | None = Field(None, description="the rig it ran on (FIBRIL_RIG_NAME of its console)")
    outcome: str | None
    controller_kind: str
    protocol: dict[str, Any]
    controller: dict[str, Any]
    rig: dict[str, Any]
    sample: dict[str, Any] = Field(description="snapshot of the sample at the start (SI units)")
    period_s: float
    expected_ticks: int
    stored_ticks: int
    results: RunResults | None = Field(description="results in SI units (N, m, s): the whole record's figures, the "
                                               "analysis by kind, what stopped the run")
    key_results: dict[str, Any] = Field(description="headline figures in display units")
    timing: dict[str, Any] | None = Field(description="loop lateness over the run [s] and real-time priority")
    failure_reason: str | None
    created_at: UtcDatetime
    started_at: UtcDatetime | None
    ended_at: UtcDatetime | None
    events: list[RunEventRead] = []


def step_key_results(step: dict[str, Any]) -> dict[str, Any]:
    """Headline step figures in display units: the raw force against the command, then the smoothed ones.

    overshoot_uN/pct: raw peak over the command; settling_time_s: in ±settling_band_uN around the
    command (None: never settles); smoothed_*: the paper's figures on a moving average of
    smoothed_window_ms, relative to the response's final value. A step stored before analysis
    version 2 has only the smoothed figures (then under the plain names): they are given as
    smoothed_* and the raw ones as None.
    """
    sm = step.get("smoothed")
    if sm is None:  # stored by the old definitions: its overshoot and settling were the smoothed ones
        sm = {"window_s": None, "overshoot_n": step.get("overshoot_n"), "overshoot_pct": step.get("overshoot_pct"),
              "settling_time_2pct_s": step.get("settling_time_2pct_s")}
        step = {k: v for k, v in step.items() if k not in ("overshoot_n", "overshoot_pct")}
    return {
        "overshoot_uN": scaled(step.get("overshoot_n"), UN_PER_N), "overshoot_pct": step.get("overshoot_pct"),
        "rise_time_s": step.get("rise_time_s"), "settling_time_s": step.get("settling_time_s"),
        "settling_band_uN": scaled(step.get("settling_band_n"), UN_PER_N),
        "steady_state_error_uN": scaled(step.get("steady_state_error_n"), UN_PER_N),
        "smoothed_overshoot_uN": scaled(sm.get("overshoot_n"), UN_PER_N), "smoothed_overshoot_pct": sm.get("overshoot_pct"),
        "smoothed_settling_time_2pct_s": sm.get("settling_time_2pct_s"),
        "smoothed_window_ms": scaled(sm.get("window_s"), MS_PER_S),
    }


def rupture_key_results(point: dict[str, Any] | None) -> dict[str, Any]:
    """The break of a ruptured run in display units: rupture_force_uN, rupture_strain_pct (None: not ruptured)."""
    p = point or {}
    return {"rupture_force_uN": scaled(p.get("force_n"), UN_PER_N),
            "rupture_strain_pct": scaled(p.get("strain"), PCT_PER_FRACTION)}


def uncertainty_of(a: dict[str, Any], name: str) -> float | None:
    """The standard uncertainty the analysis gives figure `name` (its `*_u` SI name), None when it has none."""
    u = a.get("uncertainty")
    v = u.get(name) if isinstance(u, dict) else None
    return float(v) if isinstance(v, (int, float)) else None


def ramp_key_results(a: dict[str, Any]) -> dict[str, Any]:
    """Headline figures of a ramp's analysis in display units (None where the run has none: no yield, no break);
    each stress, modulus, strain and work is followed by its standard uncertainty (`*_u_*`, same unit)."""
    return {
        "modulus_MPa": scaled(a.get("modulus_pa"), MPA_PER_PA),
        "modulus_u_MPa": scaled(uncertainty_of(a, "modulus_u_pa"), MPA_PER_PA), "modulus_r2": a.get("modulus_r2"),
        "toe_strain_pct": scaled(a.get("toe_strain"), PCT_PER_FRACTION),
        "toe_strain_u_pct": scaled(uncertainty_of(a, "toe_strain_u"), PCT_PER_FRACTION),
        "yield_stress_MPa": scaled(a.get("yield_stress_pa"), MPA_PER_PA),
        "yield_stress_u_MPa": scaled(uncertainty_of(a, "yield_stress_u_pa"), MPA_PER_PA),
        "yield_strain_pct": scaled(a.get("yield_strain"), PCT_PER_FRACTION),
        "yield_strain_u_pct": scaled(uncertainty_of(a, "yield_strain_u"), PCT_PER_FRACTION),
        "ultimate_stress_MPa": scaled(a.get("ultimate_stress_pa"), MPA_PER_PA),
        "ultimate_stress_u_MPa": scaled(uncertainty_of(a, "ultimate_stress_u_pa"), MPA_PER_PA),
        "strain_at_break_pct": scaled(a.get("strain_at_break"), PCT_PER_FRACTION),
        "strain_at_break_u_pct": scaled(uncertainty_of(a, "strain_at_break_u"), PCT_PER_FRACTION),
        "toughness_MJ_per_m3": scaled(a.get("toughness_j_per_m3"), MJ_PER_M3_PER_J_PER_M3),
        "toughness_u_MJ_per_m3": scaled(uncertainty_of(a, "toughness_u_j_per_m3"), MJ_PER_M3_PER_J_PER_M3),
        **rupture_key_results(a.get("rupture")),
    }


def relaxation_key_results(a: dict[str, Any]) -> dict[str, Any]:
    """Headline figures of a relaxation run's first level in display units (its E(t), Prony fit, relaxed fraction)."""
    levels = a.get("levels") or []
    lv = levels[0] if levels else {}
    at = lv.get("modulus_at") or {}
    fit = lv.get("prony") or {}
    out: dict[str, Any] = {
        "levels": len(levels),
        "strain_held_pct": scaled(lv.get("strain_held"), PCT_PER_FRACTION),
        "stress_peak_MPa": scaled(lv.get("stress_peak_pa"), MPA_PER_PA),
        "stress_end_MPa": scaled(lv.get("stress_end_pa"), MPA_PER_PA),
        "relaxed_fraction": lv.get("relaxed_fraction"),
    }
    for t in ("0.1", "1", "10", "100"):
        out[f"relaxation_modulus_{t}s_MPa"] = scaled(at.get(t), MPA_PER_PA)
    out["prony_terms"] = fit.get("n_terms")
    out["prony_e_inf_MPa"] = scaled(fit.get("e_inf_pa"), MPA_PER_PA)
    out["prony_times_s"] = fit.get("times_s")
    out["prony_moduli_MPa"] = None if fit.get("moduli_pa") is None else [scaled(v, MPA_PER_PA) for v in fit["moduli_pa"]]
    out["prony_rms_MPa"] = scaled(fit.get("rms_pa"), MPA_PER_PA)
    return out


def cycle_row(c: dict[str, Any]) -> dict[str, Any]:
    """One cycle's figures in display units."""
    return {
        "cycle": c.get("index"),
        "loop_area_MJ_per_m3": scaled(c.get("loop_area_j_per_m3"), MJ_PER_M3_PER_J_PER_M3),
        "loading_work_MJ_per_m3": scaled(c.get("loading_work_j_per_m3"), MJ_PER_M3_PER_J_PER_M3),
        "hysteresis": c.get("hysteresis"), "loss_coefficient": c.get("loss_coefficient"),
        "peak_stress_MPa": scaled(c.get("peak_stress_pa"), MPA_PER_PA),
        "peak_strain_pct": scaled(c.get("peak_strain"), PCT_PER_FRACTION),
        "set_strain_pct": scaled(c.get("set_strain"), PCT_PER_FRACTION),
    }


def cyclic_key_results(a: dict[str, Any]) -> dict[str, Any]:
    """Headline figures of a cyclic run in display units: the first and the steady (last) cycle, and their ratios."""
    cycles = a.get("cycles") or []
    out: dict[str, Any] = {"cycles": len(cycles), "steady_from_cycle": a.get("steady_from_cycle"),
                           "first_to_steady_loop_area": a.get("first_to_steady_loop_area"),
                           "first_to_steady_peak_stress": a.get("first_to_steady_peak_stress")}
    if cycles:
        out.update({f"first_{k}": v for k, v in cycle_row(cycles[0]).items() if k != "cycle"})
        out.update({f"steady_{k}": v for k, v in cycle_row(cycles[-1]).items() if k != "cycle"})
    return out


def key_results(run: Run) -> dict[str, Any]:
    """Headline figures of a run in display units (from its results document, any version)."""
    r = RunResults.model_validate(run.results or {})
    out: dict[str, Any] = {}
    if r.max_force_n is not None:
        out["max_force_uN"] = r.max_force_n * UN_PER_N
    if r.max_strain is not None:
        out["max_strain_pct"] = r.max_strain * PCT_PER_FRACTION
    step = r.step_metrics()
    if step:
        out.update(step_key_results(step))
    hold = r.creep_hold()
    if hold is not None:
        out["hold_force_mean_uN"], out["creep_strain_end_pct"] = hold[0] * UN_PER_N, hold[1] * PCT_PER_FRACTION
        u_end = uncertainty_of(r.analysis or {}, "strain_at_hold_end_u")
        if u_end is not None:
            out["creep_strain_end_u_pct"] = u_end * PCT_PER_FRACTION
    a = r.analysis or {}
    if run.kind == "ramp" and a.get("modulus_pa") is not None:
        out.update(ramp_key_results(a))
    elif run.kind == "cyclic" and a.get("cycles"):
        out.update(cyclic_key_results(a))
        if r.rupture_point() is not None:
            out.update(rupture_key_results(r.rupture_point()))
    elif run.kind == "relaxation" and a.get("levels"):
        out.update(relaxation_key_results(a))
        if r.rupture_point() is not None:
            out.update(rupture_key_results(r.rupture_point()))
    elif r.rupture_point() is not None:
        out.update(rupture_key_results(r.rupture_point()))
    return out


def run_summary(run: Run) -> RunSummary:
    return RunSummary(id=run.id, kind=run.kind, status=run.status, rig_name=run.rig_name, outcome=run.outcome,
                      controller_kind=run.controller_kind,
                      created_at=run.created_at, ended_at=run.ended_at, stored_ticks=run.stored_ticks,
                      key_results=key_results(run))


def run_read(run: Run, with_events: bool = True) -> RunRead:
    return RunRead(
        id=run.id, sample_id=run.sample_id, kind=run.kind, status=run.status, rig_name=run.rig_name, outcome=run.outcome,
        controller_kind=run.controller_kind, protocol=run.protocol, controller=run.controller, rig=run.rig,
        sample=run.sample_snapshot, period_s=run.period_s, expected_ticks=run.expected_ticks,
        stored_ticks=run.stored_ticks, results=run.results, key_results=key_results(run), timing=run.timing,
        failure_reason=run.failure_reason, created_at=run.created_at, started_at=run.started_at, ended_at=run.ended_at,
        events=[RunEventRead(seq=e.seq, kind=e.kind, message=e.message, data=e.data, created_at=e.created_at)
                for e in run.events] if with_events else [],
    )


# -- the rig and the console's live state (GET /api/rig, the e-stop and re-arm answers, /ws/live "state") ----
class RigLimitsRead(BaseModel):
    x_min_um: float = Field(description="lowest piezo position command [µm]")
    x_max_um: float = Field(description="highest piezo position command [µm]")
    force_max_uN: float = Field(description="largest force the sensor measures [µN]")


class RigStatusRead(BaseModel):
    backend: str = Field(description="sim, gcs, daq or pi_daq")
    name: str | None = Field(None, description="the rig's name (FIBRIL_RIG_NAME): its selected calibration record is in use")
    state: str = Field(description="idle, running, retracting, estopped, fault, or an operation: jogging, returning, "
                       "unloading, taring, finding_slack; offline before the loop runs")
    force_uN: float | None = Field(None, description="the force the loop read last, during a run too [µN]")
    x_p_um: float | None = Field(None, description="the piezo position the loop read last, during a run too [µm]")
    ticks: int | None = Field(None, description="ticks the loop has done since it started")
    realtime_priority: bool | None = Field(None, description="whether the loop runs at SCHED_FIFO")
    loop_epoch_monotonic_ns: int | None = Field(
        None, description="tick k is due at this + k·period_s on the host's CLOCK_MONOTONIC [ns]")
    limits: RigLimitsRead | None = None
    period_s: float | None = Field(None, description="the loop's period [s]")
    tare: dict[str, Any] | None = Field(None, description="the tare in use: offset_uN, at (when), n_ticks, std_uN; "
                                        "null: not tared since the console started")
    operation: dict[str, Any] | None = Field(None, description="the latest rig operation: op, status (running, done, "
                                             "refused, limit, failed, estop, fault), reason, result (display units), "
                                             "started_at, ended_at")
    mounted_sample_id: int | None = Field(None, description="the sample of the latest run or find slack")
    last_fault: str | None = Field(None, description="why the rig went to fault (null once re-armed)")
    stop: dict[str, Any] | None = Field(None, description="the e-stop or fault the rig is in: kind, reason, at (when); "
                                        "null once re-armed")


class RunProgressRead(BaseModel):
    id: int
    elapsed_s: float
    total_s: float
    elapsed_ticks: int
    expected_ticks: int
    phase: str = Field(description="name of the protocol segment running now (approach before the first setpoint, "
                       "held while held); done at the end")
    held: bool = Field(False, description="the programme's clock is stopped by a hold")
    kind: str | None = Field(None, description="the run's protocol kind")
    sample: dict[str, Any] | None = Field(None, description="the run's sample: id and label")
    protocol: dict[str, Any] | None = Field(None, description="the run's protocol as stored (display units)")
    controller: str | None = Field(None, description="the run's controller kind, as planned")


class QueueProgressRead(BaseModel):
    id: int
    name: str | None
    status: str
    items: int
    done: int = Field(description="items that have ended")
    current_position: int | None = Field(description="position of the item running now")


class ViewRead(BaseModel):
    url: str
    port: int
    loopback_only: bool
    deflection_gain: float
    frames: int


class ConsoleStateRead(BaseModel):
    """The rig, the running test's progress, the open queue and the 3D view."""

    rig: RigStatusRead
    run: RunProgressRead | None = None
    queue: QueueProgressRead | None = None
    view: ViewRead | None = None


class RigCommandRead(ConsoleStateRead):
    accepted: bool = Field(description="the command was passed to the loop (it acts at its next tick)")


class JogCreate(BaseModel):
    """Move the piezo by dx_um or to to_um (one of them), at a bounded speed; it stops at the travel's ends."""

    model_config = ConfigDict(extra="forbid")

    dx_um: float | None = Field(None, ge=-200, le=200, description="move by this much [µm] (positive pulls)")
    to_um: float | None = Field(None, ge=-1000, le=1000, description="move to this piezo position [µm]")
    speed_um_per_s: float | None = Field(None, gt=0, le=100, description="speed [µm/s] (default 10)")

    @model_validator(mode="after")
    def _one(self) -> JogCreate:
        if (self.dx_um is None) == (self.to_um is None):
            raise ValueError("give dx_um or to_um, not both and not neither")
        return self


class UnloadCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    force_uN: float = Field(0.0, ge=0, le=1000, description="the force to bring the fibril to [µN] (0: unloaded)")
    rate_uN_per_s: float | None = Field(None, gt=0, le=100, description="rate of the force setpoint [µN/s] (default 1)")


class ReturnCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    to: Literal["slack", "run_start"] | None = Field(
        None, description="slack: the mounted sample's slack position; run_start: the last run's start position; "
        "default: slack if known, else run_start")
    speed_um_per_s: float | None = Field(None, gt=0, le=100, description="speed [µm/s] (default 10)")


class TareCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    n_ticks: int | None = Field(None, ge=20, le=5_000, description="readings to average (default 500; at most 5000, since "
                                "the answer waits for them: 5 s at 1 kHz)")


class FindSlackCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    length_at_um: float | None = Field(
        None, ge=-1000, le=1000, description="piezo position at which the sample's length_um was measured [µm] "
        "(default: where the search starts)")
    backoff_um: float | None = Field(None, gt=0, le=50, description="back off this much before and after [µm] (default 5)")
    speed_um_per_s: float | None = Field(None, gt=0, le=20, description="approach speed [µm/s] (default 1)")
    max_travel_um: float | None = Field(None, gt=0, le=100, description="give up after this much approach [µm] (default 30)")


class RigOperationRead(ConsoleStateRead):
    accepted: bool = Field(description="the operation was passed to the loop; follow it in rig.operation")


class HealthRead(BaseModel):
    status: str = Field(description="ok, or fault (with the reason) when the loop is gone or the rig faulted")
    loop_alive: bool
    rig: str = Field(description="the rig's backend")
    rig_state: str | None
    reason: str | None


# -- queues and calibrations ---------------------------------------------------------------------
class QueueItemRead(BaseModel):
    position: int
    sample_id: int
    protocol: dict[str, Any]
    controller: dict[str, Any]
    allow_ruptured: bool
    status: str
    run_id: int | None
    error: str | None


class QueueRead(BaseModel):
    id: int
    name: str | None
    status: str
    rig_name: str | None = Field(None, description="the rig whose console runs the queue")
    rest_s: float
    stop_on_failure: bool
    reason: str | None
    created_at: UtcDatetime
    started_at: UtcDatetime | None
    ended_at: UtcDatetime | None
    items: list[QueueItemRead]

    @classmethod
    def of(cls, q: RunQueue) -> QueueRead:
        return cls(id=q.id, name=q.name, status=q.status, rig_name=q.rig_name, rest_s=q.rest_s, stop_on_failure=q.stop_on_failure,
                   reason=q.reason, created_at=q.created_at, started_at=q.started_at, ended_at=q.ended_at,
                   items=[QueueItemRead(position=i.position, sample_id=i.sample_id, protocol=i.protocol,
                                        controller=i.controller, allow_ruptured=i.allow_ruptured, status=i.status, run_id=i.run_id, error=i.error)
                          for i in q.items])


class CalibrationRead(BaseModel):
    """A stored record (`record`, SI units as stored) with what the console derives from it."""

    id: int
    rig_name: str
    calibrated_on: date
    kc_n_per_m: float
    selected: bool
    created_at: UtcDatetime
    record: dict[str, Any]
    kc_effective_n_per_m: float = Field(description="K_c with the load-position correction [N/m] (K_c without one)")
    kc_relative_uncertainty: float = Field(description="u(K_c)/K_c")
    invols_m_per_v: float | None = Field(description="deflection sensitivity InvOLS [m/V], if the record has one")
    force_sensitivity_n_per_v: float = Field(description="force sensitivity in use [N/V] (K_eff·InvOLS with an InvOLS)")
    force_relative_uncertainty: float | None = Field(
        description="u(F)/F of the force calibration: K_eff and InvOLS in quadrature (null when the record states none)")

    @classmethod
    def of(cls, r: CalibrationRecord) -> CalibrationRead:
        cal = Calibration.model_validate(r.document)
        return cls(id=r.id, rig_name=r.rig_name, calibrated_on=r.calibrated_on, kc_n_per_m=r.kc_n_per_m,
                   selected=r.selected, created_at=r.created_at, record=r.document,
                   kc_effective_n_per_m=cal.kc_effective_n_per_m, kc_relative_uncertainty=cal.kc_relative_uncertainty(),
                   invols_m_per_v=cal.invols_m_per_v, force_sensitivity_n_per_v=cal.force_sensitivity_n_per_v,
                   force_relative_uncertainty=cal.force_relative_uncertainty())


_RAMP_MAX = 200_000
_Position = Annotated[float, Field(ge=-1.0, le=1.0)]
_Volts = Annotated[float, Field(ge=-1000.0, le=1000.0)]


class InvolsRamp(BaseModel):
    """One pass of a contact ramp against a rigid stop, as measured (SI: metres and volts)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    x_p_m: list[_Position] = Field(min_length=1, max_length=_RAMP_MAX, description="closed-loop piezo position of each sample [m]")
    volts: list[_Volts] = Field(min_length=1, max_length=_RAMP_MAX, description="force-sensor output of each sample [V]")
    measured_on: date | None = Field(None, description="date of the ramp (default: today, UTC)")
    select: StrictBool = Field(True, description="make the new record the one in use for its rig")


class InvolsResult(BaseModel):
    """The fitted InvOLS, the new record it went into and the change from the previous record."""

    calibration: CalibrationRead
    derived_from: int
    invols_m_per_v: float
    invols_uncertainty_m_per_v: float
    previous_invols_m_per_v: float
    previous_invols_source: str = Field(description="'record', or 'implied by force sensitivity / K_eff' for a record without InvOLS")
    invols_change_pct: float = Field(description="change of InvOLS against the previous record [%]")
    force_sensitivity_n_per_v: float
    previous_force_sensitivity_n_per_v: float
    contact_position_m: float
    free_level_v: float = Field(description="sensor output of the free lever before contact [V] (compare with force_offset_v)")
    r_squared: float
    slope_change: float = Field(description="relative change of the contact slope across the fit (curvature)")
    contact_points: int
    total_points: int
