"""/api/samples: register fibril samples, query them, list their runs, a nominal fibril model for each."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, status
from pydantic import BaseModel, Field, ValidationError
from sqlalchemy import exists, func, select
from sqlalchemy.exc import IntegrityError

from controller import NominalModel
from controller.stability import sample_nominal

from .. import calibrations
from ..control_plan import identified_nominal
from ..errors import Conflict, NotFound, Unprocessable
from ..storage.models import Run, Sample, utcnow
from ..units import M_PER_NM, M_PER_UM, PA_PER_MPA, UN_PER_N
from .deps import ConsoleDep, ManagerDep, SessionDep
from .filters import RunKind, SampleFilter, sample_filter
from .problems import DB_ID_MAX, responses
from .schemas import FindSlackCreate, RigOperationRead, SampleCreate, SampleDetail, SampleRead, SampleUpdate, run_summary

router = APIRouter(prefix="/api/samples", tags=["samples"])

_NOT_FOUND = "sample {} does not exist"

SampleId = Annotated[int, Path(ge=1, le=DB_ID_MAX, description="sample id")]


def _to_columns(data: dict[str, object]) -> dict[str, object]:
    out = dict(data)
    if "diameter_nm" in out:
        v = out.pop("diameter_nm")
        out["diameter_m"] = None if v is None else float(v) * M_PER_NM  # type: ignore[arg-type]
    if "diameter_u_nm" in out:
        v = out.pop("diameter_u_nm")
        out["diameter_uncertainty_m"] = None if v is None else float(v) * M_PER_NM  # type: ignore[arg-type]
    if "diameter_method" in out:
        v = out["diameter_method"]
        out["diameter_method"] = None if v is None else getattr(v, "value", v)
    if "length_um" in out:
        v = out.pop("length_um")
        out["length_m"] = None if v is None else float(v) * M_PER_UM  # type: ignore[arg-type]
    return out


def _check_diameter_uncertainty(diameter_m: float | None, u_m: float | None, field: str) -> None:
    """A diameter's uncertainty is below the diameter itself, and needs a diameter to belong to."""
    if u_m is None:
        return
    if diameter_m is None:
        raise Unprocessable(("body", field), "diameter_u_nm needs a diameter: give diameter_nm too")
    if not u_m < diameter_m:
        raise Unprocessable(("body", field), f"diameter_u_nm ({u_m / M_PER_NM:g} nm) must be less than the diameter "
                                             f"({diameter_m / M_PER_NM:g} nm): it is one standard deviation")


@router.get("", response_model=list[SampleRead])
def list_samples(
    session: SessionDep,
    where: Annotated[SampleFilter, Depends(sample_filter)],
    has_run_kind: Annotated[RunKind | None, Query(description="only samples with a run of this kind")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> list[SampleRead]:
    """Samples matching every filter given."""
    q = where.apply(select(Sample))
    if has_run_kind:
        q = q.where(exists().where((Run.sample_id == Sample.id) & (Run.kind == has_run_kind.value)))
    rows = session.scalars(q.order_by(Sample.id).limit(limit).offset(offset)).all()
    counts = dict(session.execute(select(Run.sample_id, func.count()).where(Run.sample_id.in_([s.id for s in rows]))
                                  .group_by(Run.sample_id)).all())
    return [SampleRead.of(s, counts.get(s.id, 0)) for s in rows]


@router.post("", response_model=SampleRead, status_code=status.HTTP_201_CREATED, responses=responses(409))
def create_sample(body: SampleCreate, session: SessionDep) -> SampleRead:
    """Register a sample (the label must be new)."""
    if session.scalar(select(Sample.id).where(Sample.label == body.label)) is not None:
        raise Conflict(f"a sample labelled {body.label!r} exists already")
    columns = _to_columns(body.model_dump())
    _check_diameter_uncertainty(columns.get("diameter_m"), columns.get("diameter_uncertainty_m"),  # type: ignore[arg-type]
                                "diameter_u_nm")
    s = Sample(**columns)
    session.add(s)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(f"a sample labelled {body.label!r} exists already") from None
    return SampleRead.of(s)


@router.get("/{sample_id}", response_model=SampleDetail, responses=responses(404))
def get_sample(sample_id: SampleId, session: SessionDep) -> SampleDetail:
    """One sample with its runs and their key results."""
    s = session.get(Sample, sample_id)
    if s is None:
        raise NotFound(_NOT_FOUND.format(sample_id))
    base = SampleRead.of(s, len(s.runs))
    return SampleDetail(**base.model_dump(), runs=[run_summary(r) for r in s.runs])


@router.patch("/{sample_id}", response_model=SampleRead, responses=responses(404, 409))
def update_sample(sample_id: SampleId, body: SampleUpdate, session: SessionDep) -> SampleRead:
    """Change a sample's fields (those given); `ruptured: false` clears the rupture mark, `true` sets one by hand."""
    s = session.get(Sample, sample_id)
    if s is None:
        raise NotFound(_NOT_FOUND.format(sample_id))
    changes = _to_columns(body.model_dump(exclude_unset=True))
    ruptured = changes.pop("ruptured", None)
    if ruptured is False:  # the operator judged the fibril intact
        changes["ruptured_at"] = None
        changes["ruptured_run_id"] = None
    elif ruptured is True and s.ruptured_at is None:  # seen broken by the operator (outside a run's detector)
        changes["ruptured_at"] = utcnow()
        changes["ruptured_run_id"] = None
    if "label" in changes and changes["label"] is None:
        raise Unprocessable(("body", "label"), "label cannot be removed; give a new label or leave it out")
    if changes.get("label") not in (None, s.label) and session.scalar(select(Sample.id).where(Sample.label == changes["label"])):
        raise Conflict(f"a sample labelled {changes['label']!r} exists already")
    if "diameter_m" in changes or "diameter_uncertainty_m" in changes:
        _check_diameter_uncertainty(changes.get("diameter_m", s.diameter_m),  # type: ignore[arg-type]
                                    changes.get("diameter_uncertainty_m", s.diameter_uncertainty_m),  # type: ignore[arg-type]
                                    "diameter_u_nm" if "diameter_uncertainty_m" in changes else "diameter_nm")
    for k, v in changes.items():
        setattr(s, k, v)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(f"a sample labelled {changes['label']!r} exists already") from None
    return SampleRead.of(s, len(s.runs))


@router.delete("/{sample_id}", status_code=status.HTTP_204_NO_CONTENT, responses=responses(404, 409))
def delete_sample(sample_id: SampleId, session: SessionDep) -> None:
    """Delete a sample that has no runs (runs are never deleted with their sample)."""
    s = session.get(Sample, sample_id)
    if s is None:
        raise NotFound(_NOT_FOUND.format(sample_id))
    if s.runs:
        raise Conflict(f"sample {s.label!r} has {len(s.runs)} runs and cannot be deleted")
    session.delete(s)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(f"sample {s.label!r} is still named by a run queue and cannot be deleted") from None


class SampleNominal(BaseModel):
    """Nominal fibril model of a sample (the controller's `nominal` fields, SI) and what it was built from."""

    kc_n_per_m: float = Field(description="cantilever spring constant K_c^nom [N/m]: the rig's calibration in use")
    kf_n_per_m: float = Field(description="fibril spring coefficient K_f^nom = E·A/L0 [N/m]")
    df_ns_per_m: float = Field(description="fibril damper coefficient D_f^nom [N·s/m] (the paper's D_f/K_f kept)")
    mf_kg: float = Field(description="fibril mass coefficient M_f^nom [kg] (the paper's M_f/K_f kept)")
    modulus_MPa: float = Field(description="Young's modulus E the stiffness was computed with [MPa]")
    kc_source: str = Field(description="where K_c came from: the rig's selected calibration record or its model")


@router.get("/{sample_id}/nominal", response_model=SampleNominal, responses=responses(404))
def sample_nominal_model(
    sample_id: SampleId,
    session: SessionDep,
    console: ConsoleDep,
    modulus_MPa: Annotated[float, Query(gt=0, le=100_000, allow_inf_nan=False,
                                        description="Young's modulus of the stiffest region the test reaches [MPa]")] = 300.0,
) -> SampleNominal:
    """Nominal model for the controller from the sample's diameter and length: K_f = E·A/L0, A = πd²/4."""
    s = session.get(Sample, sample_id)
    if s is None:
        raise NotFound(_NOT_FOUND.format(sample_id))
    missing = [name for name, v in (("diameter_nm", s.diameter_m), ("length_um", s.length_m)) if not v]
    if missing:
        raise Unprocessable(("path", "sample_id"), f"sample {s.label!r} has no {' and no '.join(missing)}; set it to compute a nominal model")
    try:
        kc, cal = calibrations.snapshot(session, console.settings.rig_name, console.rig.describe())
        source = f"calibration record {cal['id']}" if cal.get("source") == "record" else str(cal.get("source"))
    except NotFound:
        kc, source = NominalModel().kc_n_per_m, "no calibration selected: the paper's K_c"
    assert s.diameter_m is not None and s.length_m is not None
    try:
        nominal = sample_nominal(s.diameter_m, s.length_m, modulus_MPa * PA_PER_MPA, kc_n_per_m=kc)
    except ValidationError as exc:
        first = exc.errors()[0]
        why = f"{'.'.join(str(p) for p in first['loc'])}: {first['msg']}"
        raise Unprocessable(("query", "modulus_MPa"), f"at {modulus_MPa:g} MPa this sample's nominal model leaves the controller's bounds ({why})") from None
    return SampleNominal(**nominal.model_dump(), modulus_MPa=modulus_MPa, kc_source=source)


class SampleIdentified(BaseModel):
    """The latest trusted identification of a sample at its preload (by `auto`'s probe), and the nominal it gives."""

    run_id: int = Field(description="the run whose probe identified it")
    series_stiffness_N_per_m: float = Field(description="cantilever and fibril in series, k_s [N/m]")
    series_stiffness_sd_N_per_m: float = Field(description="standard uncertainty of k_s [N/m]")
    fibril_stiffness_N_per_m: float | None = Field(description="K_f from 1/k_s = 1/K_c + 1/K_f [N/m] (null: not resolved)")
    fibril_stiffness_sd_N_per_m: float | None = Field(description="standard uncertainty of K_f [N/m]")
    piezo_bandwidth_Hz: float | None = Field(description="identified −3 dB bandwidth of the piezo in its own loop [Hz]")
    force_at_probe_uN: float = Field(description="force the probe ran at [µN]")
    nominal: NominalModel = Field(description="the paper controllers' nominal from it (K_f with the paper's D_f/K_f, M_f/K_f)")


@router.get("/{sample_id}/identified", response_model=SampleIdentified, responses=responses(404))
def sample_identified(sample_id: SampleId, session: SessionDep) -> SampleIdentified:
    """The newest run of this sample whose identification at the preload was trusted, as a nominal for the paper's controllers."""
    s = session.get(Sample, sample_id)
    if s is None:
        raise NotFound(_NOT_FOUND.format(sample_id))
    runs = session.scalars(select(Run).where(Run.sample_id == sample_id).order_by(Run.id.desc())).all()
    for run in runs:
        ident = ((run.results or {}).get("controller") or {}).get("identification") or {}
        if not ident.get("trusted"):
            continue
        kf = ident.get("fibril_stiffness_n_per_m") or ident.get("fibril_stiffness_min_n_per_m")
        kc = float(ident["kc_n_per_m"])
        return SampleIdentified(
            run_id=run.id, series_stiffness_N_per_m=ident["series_stiffness_n_per_m"],
            series_stiffness_sd_N_per_m=ident["series_stiffness_sd_n_per_m"],
            fibril_stiffness_N_per_m=ident.get("fibril_stiffness_n_per_m"),
            fibril_stiffness_sd_N_per_m=ident.get("fibril_stiffness_sd_n_per_m"),
            piezo_bandwidth_Hz=ident.get("piezo_bandwidth_hz"), force_at_probe_uN=ident["force_at_probe_n"] * UN_PER_N,
            nominal=identified_nominal(kc, float(kf)) if kf else NominalModel(kc_n_per_m=kc),
        )
    raise NotFound(f"no run of sample {s.label!r} has a trusted identification yet: "
                        "run a test with the controller auto and a preload hold of at least 0.35 s")


@router.post("/{sample_id}/find-slack", response_model=RigOperationRead, status_code=status.HTTP_202_ACCEPTED,
             responses=responses(404, 409))
def find_slack(sample_id: SampleId, manager: ManagerDep, console: ConsoleDep,
               body: FindSlackCreate | None = None) -> dict[str, object]:
    """Back off, approach until the averaged force rises above the noise, back off again; the slack position and the
    length L0 there (with their uncertainty) are stored on the sample, and its later runs measure strain from them."""
    body = body or FindSlackCreate()

    def um(v: float | None) -> float | None:
        return None if v is None else v * M_PER_UM

    manager.find_slack(sample_id, um(body.length_at_um), um(body.backoff_um), um(body.speed_um_per_s),
                       um(body.max_travel_um))
    return {"accepted": True, **console.state()}
