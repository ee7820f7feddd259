"""/api/results: analysed results of runs across samples, with the samples' fields; JSON or CSV."""

from __future__ import annotations

import csv
import io
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query
from fastapi.responses import Response
from sqlalchemy import select

from controller import ControllerKind

from ..storage.models import Run, Sample
from ..units import MPA_PER_PA, NM_PER_M, PA_PER_MPA, PCT_PER_FRACTION, UM_PER_M, UN_PER_N, scaled
from .deps import SessionDep
from .filters import SampleFilter, sample_filter
from .problems import DB_ID_MAX
from .schemas import cycle_row, ramp_key_results, step_key_results, uncertainty_of

router = APIRouter(prefix="/api/results", tags=["results"])

def _sample_fields(run: Run, sample: Sample) -> dict[str, Any]:
    return {
        "run_id": run.id, "sample_id": sample.id, "label": sample.label, "species": sample.species,
        "tissue": sample.tissue, "donor_age": sample.donor_age,
        "diameter_nm": None if sample.diameter_m is None else round(sample.diameter_m * NM_PER_M, 6),
        "diameter_u_nm": None if sample.diameter_uncertainty_m is None else round(sample.diameter_uncertainty_m * NM_PER_M, 6),
        "diameter_method": sample.diameter_method,
        "length_um": None if sample.length_m is None else round(sample.length_m * UM_PER_M, 6),
        "rig_name": run.rig_name, "controller": run.controller_kind, "status": run.status, "outcome": run.outcome,
        "ended_at": run.ended_at.isoformat() if run.ended_at else None,
    }


def _force_u_pct(a: dict[str, Any]) -> float | None:
    """The calibration's relative force uncertainty [%] the analysis used."""
    return scaled(uncertainty_of(a, "force_rel"), PCT_PER_FRACTION)


def _dma_rows(a: dict[str, Any]) -> list[dict[str, Any]]:
    u = a.get("uncertainty") or {}
    points_u = u.get("points")
    u_points: list[Any] = points_u if isinstance(points_u, list) else []
    rows = []
    for i, p in enumerate(a.get("points", [])):
        pu = {"uncertainty": u_points[i] if i < len(u_points) else {}}
        rows.append({
            "frequency_hz": p["frequency_hz"],
            "storage_modulus_MPa": scaled(p["storage_modulus_pa"], MPA_PER_PA),
            "storage_modulus_u_MPa": scaled(uncertainty_of(pu, "storage_modulus_u_pa"), MPA_PER_PA),
            "loss_modulus_MPa": scaled(p["loss_modulus_pa"], MPA_PER_PA),
            "loss_modulus_u_MPa": scaled(uncertainty_of(pu, "loss_modulus_u_pa"), MPA_PER_PA),
            "tan_delta": p["tan_delta"],
            "tan_delta_u": uncertainty_of(pu, "tan_delta_u"),
            "modulus_abs_MPa": scaled(p["modulus_abs_pa"], MPA_PER_PA),
            "modulus_abs_u_MPa": scaled(uncertainty_of(pu, "modulus_abs_u_pa"), MPA_PER_PA),
            "stress_mean_MPa": scaled(p["stress_mean_pa"], MPA_PER_PA),
            "stress_amplitude_MPa": scaled(p["stress_amplitude_pa"], MPA_PER_PA),
            "stress_amplitude_u_MPa": scaled(uncertainty_of(pu, "stress_amplitude_u_pa"), MPA_PER_PA),
            "strain_amplitude_pct": scaled(p["strain_amplitude"], PCT_PER_FRACTION),
            "strain_amplitude_u_pct": scaled(uncertainty_of(pu, "strain_amplitude_u"), PCT_PER_FRACTION),
            "force_harmonic2_ratio": p["force_harmonic2_ratio"],
            "cycles_analysed": p["cycles_analysed"],
            "force_u_pct": _force_u_pct(a),
        })
    return rows


def _creep_row(a: dict[str, Any]) -> dict[str, Any]:
    u_at = (a.get("uncertainty") or {}).get("compliance_u_at") or {}
    row: dict[str, Any] = {
        "hold_force_mean_uN": scaled(a.get("hold_force_mean_n"), UN_PER_N),
        "stress_MPa": scaled(a.get("stress_pa"), MPA_PER_PA),
        "stress_u_MPa": scaled(uncertainty_of(a, "stress_u_pa"), MPA_PER_PA),
        "hold_s": a.get("hold_s"),
        "instantaneous_compliance_per_MPa": scaled(a.get("instantaneous_compliance_per_pa"), PA_PER_MPA),
        "instantaneous_compliance_u_per_MPa": scaled(uncertainty_of(a, "instantaneous_compliance_u_per_pa"), PA_PER_MPA),
    }
    for t, j in (a.get("compliance_at") or {}).items():
        row[f"compliance_{t}s_per_MPa"] = scaled(j, PA_PER_MPA)
        row[f"compliance_{t}s_u_per_MPa"] = scaled(u_at.get(t), PA_PER_MPA)
    row["creep_rate_pct_per_min"] = scaled(a.get("creep_rate_per_s"), PCT_PER_FRACTION * 60)
    row["strain_at_hold_end_pct"] = scaled(a.get("strain_at_hold_end"), PCT_PER_FRACTION)
    row["strain_at_hold_end_u_pct"] = scaled(uncertainty_of(a, "strain_at_hold_end_u"), PCT_PER_FRACTION)
    for name in ("sls", "burgers", "prony"):
        fit = a.get(name) or {}
        row[f"{name}_r2"] = fit.get("r2")
    rec = a.get("recovery") or {}
    row["recovered_fraction"] = rec.get("recovered_fraction")
    row["permanent_strain_pct"] = scaled(rec.get("permanent_strain"), PCT_PER_FRACTION)
    row["force_u_pct"] = _force_u_pct(a)
    return row


def _step_row(a: dict[str, Any]) -> dict[str, Any]:
    """The step figures under the names of a run's key results: raw against the command, then smoothed_*."""
    m = a.get("metrics") or {}
    return {
        "step_uN": scaled(m.get("step_n"), UN_PER_N),
        **step_key_results(m),
        "stress_step_MPa": scaled(a.get("stress_step_pa"), MPA_PER_PA),
        "stress_step_u_MPa": scaled(uncertainty_of(a, "stress_step_u_pa"), MPA_PER_PA),
        "strain_step_pct": scaled(a.get("strain_step"), PCT_PER_FRACTION),
        "strain_step_u_pct": scaled(uncertainty_of(a, "strain_step_u"), PCT_PER_FRACTION),
        "secant_modulus_MPa": scaled(a.get("secant_modulus_pa"), MPA_PER_PA),
        "secant_modulus_u_MPa": scaled(uncertainty_of(a, "secant_modulus_u_pa"), MPA_PER_PA),
        "force_u_pct": _force_u_pct(a),
    }


def _ramp_row(a: dict[str, Any], protocol: dict[str, Any]) -> dict[str, Any]:
    """A ramp's figures under the names of its key results, after the loading rate and whether it broke."""
    return {"rate_uN_per_s": protocol.get("rate_uN_per_s"), "ruptured": a.get("ruptured"), **ramp_key_results(a),
            "force_u_pct": _force_u_pct(a)}


def _relaxation_rows(a: dict[str, Any], protocol: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per level: the held strain, E(t) at the decade times, the relaxed fraction and the Prony fit."""
    rows = []
    for lv in a.get("levels") or []:
        fit = lv.get("prony") or {}
        row: dict[str, Any] = {
            "level": lv.get("index"), "levels": len(a.get("levels") or []),
            "rate_pct_per_s": protocol.get("rate_pct_per_s"), "hold_s": lv.get("hold_s"),
            "strain_commanded_pct": scaled(lv.get("strain_commanded"), PCT_PER_FRACTION),
            "strain_held_pct": scaled(lv.get("strain_held"), PCT_PER_FRACTION),
            "strain_step_pct": scaled(lv.get("strain_step"), PCT_PER_FRACTION),
            "stress_peak_MPa": scaled(lv.get("stress_peak_pa"), MPA_PER_PA),
            "stress_end_MPa": scaled(lv.get("stress_end_pa"), MPA_PER_PA),
            "relaxed_fraction": lv.get("relaxed_fraction"),
        }
        for t, e in (lv.get("modulus_at") or {}).items():
            row[f"relaxation_modulus_{t}s_MPa"] = scaled(e, MPA_PER_PA)
        row["prony_terms"] = fit.get("n_terms")
        row["prony_e_inf_MPa"] = scaled(fit.get("e_inf_pa"), MPA_PER_PA)
        for k, (lam, ek) in enumerate(zip(fit.get("times_s") or [], fit.get("moduli_pa") or []), 1):
            row[f"prony_time_{k}_s"] = lam
            row[f"prony_modulus_{k}_MPa"] = scaled(ek, MPA_PER_PA)
        row["prony_rms_MPa"] = scaled(fit.get("rms_pa"), MPA_PER_PA)
        row["prony_r2"] = fit.get("r2")
        rows.append(row)
    return rows


def _cyclic_rows(a: dict[str, Any], protocol: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per cycle, after the protocol's mode and levels."""
    head = {k: protocol.get(k) for k in ("mode", "lower_pct", "upper_pct", "rate_pct_per_s", "lower_uN", "upper_uN",
                                         "rate_uN_per_s")}
    return [head | cycle_row(c) for c in a.get("cycles") or []]


ResultStatus = Literal["completed", "aborted", "failed", "interrupted", "any"]


@router.get("", response_model=None, responses={
    200: {"description": "the rows as JSON (default) or CSV",
          "content": {"application/json": {"schema": {"type": "object"}}, "text/csv": {"schema": {"type": "string"}}}},
})
def results(
    session: SessionDep,
    kind: Annotated[Literal["step", "creep", "dma", "ramp", "relaxation", "cyclic"], Query(description="which analysis")],
    where: Annotated[SampleFilter, Depends(sample_filter)],
    sample_id: Annotated[int | None, Query(ge=1, le=DB_ID_MAX)] = None,
    controller: Annotated[ControllerKind | None, Query(description="only runs with this controller")] = None,
    rig_name: Annotated[str | None, Query(min_length=1, max_length=100, description="only runs on this rig")] = None,
    format: Annotated[Literal["json", "csv"], Query()] = "json",
    status: Annotated[ResultStatus, Query(
        description="only runs that ended so (default completed: a run aborted, failed or interrupted is left out "
                    "unless asked for; any: every run)")] = "completed",
) -> Any:
    """Per-run (DMA: per run and frequency; relaxation: per run and level; cyclic: per run and cycle) analysed values in display units, with the sample's fields."""
    q = select(Run, Sample).join(Sample, Run.sample_id == Sample.id).where(Run.kind == kind)
    if status != "any":
        q = q.where(Run.status == status)
    q = where.apply(q)
    if sample_id is not None:
        q = q.where(Sample.id == sample_id)
    if controller:
        q = q.where(Run.controller_kind == controller.value)
    if rig_name is not None:
        q = q.where(Run.rig_name == rig_name)
    rows: list[dict[str, Any]] = []
    for run, sample in session.execute(q.order_by(Run.id)).all():
        a = (run.results or {}).get("analysis") or {}
        if not a or a.get("error"):
            continue
        base = _sample_fields(run, sample) | {"analysis_version": a.get("version")}
        if kind == "dma":
            rows.extend(base | r for r in _dma_rows(a))
        elif kind == "creep":
            rows.append(base | _creep_row(a))
        elif kind == "ramp":
            rows.append(base | _ramp_row(a, run.protocol or {}))
        elif kind == "relaxation":
            rows.extend(base | r for r in _relaxation_rows(a, run.protocol or {}))
        elif kind == "cyclic":
            rows.extend(base | r for r in _cyclic_rows(a, run.protocol or {}))
        else:
            rows.append(base | _step_row(a))
    if format == "json":
        return {"kind": kind, "n": len(rows), "rows": rows}
    buf = io.StringIO()
    columns: list[str] = []
    for r in rows:
        columns.extend(k for k in r if k not in columns)
    w = csv.DictWriter(buf, fieldnames=columns or ["run_id"])
    w.writeheader()
    w.writerows(rows)
    return Response(buf.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="{kind}-results.csv"'})
