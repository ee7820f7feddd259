"""/api/calibrations: dated calibration records per rig; one selected per rig for new runs."""

from __future__ import annotations

import datetime as _dt
from typing import Annotated

from fastapi import APIRouter, Path, Query, status
from pydantic import AfterValidator
from sqlalchemy import select

from hardware import Calibration
from hardware.invols import InvolsFitError, fit_invols

from .. import calibrations
from ..errors import NotFound, Unprocessable
from ..storage.models import CalibrationRecord
from ..text import single_line
from .deps import SessionDep
from .problems import DB_ID_MAX, responses
from .schemas import CalibrationRead, InvolsRamp, InvolsResult

router = APIRouter(prefix="/api/calibrations", tags=["calibrations"])

CalibrationId = Annotated[int, Path(ge=1, le=DB_ID_MAX, description="calibration record id")]


@router.get("", response_model=list[CalibrationRead])
def list_calibrations(
    session: SessionDep,
    rig_name: Annotated[str | None, Query(max_length=100), AfterValidator(single_line)] = None,
) -> list[CalibrationRead]:
    """Records, newest calibration first."""
    q = select(CalibrationRecord)
    if rig_name:
        q = q.where(CalibrationRecord.rig_name == rig_name)
    rows = session.scalars(q.order_by(CalibrationRecord.calibrated_on.desc(), CalibrationRecord.id.desc())).all()
    return [CalibrationRead.of(r) for r in rows]


@router.post("", response_model=CalibrationRead, status_code=status.HTTP_201_CREATED)
def add_calibration(
    body: Calibration,
    session: SessionDep,
    select_it: Annotated[bool, Query(alias="select", description="make it the record in use for its rig")] = False,
) -> CalibrationRead:
    """Store a calibration record (SI units: K_c in N/m, scales in SI per volt)."""
    rec = calibrations.add(session, body, select_it)
    session.commit()
    return CalibrationRead.of(rec)


@router.get("/{calibration_id}", response_model=CalibrationRead, responses=responses(404))
def get_calibration(calibration_id: CalibrationId, session: SessionDep) -> CalibrationRead:
    rec = session.get(CalibrationRecord, calibration_id)
    if rec is None:
        raise NotFound(f"calibration {calibration_id} does not exist")
    return CalibrationRead.of(rec)


@router.post("/{calibration_id}/select", response_model=CalibrationRead, responses=responses(404))
def select_calibration(calibration_id: CalibrationId, session: SessionDep) -> CalibrationRead:
    """Use this record for every new run on its rig (runs keep the record they started with)."""
    rec = calibrations.choose(session, calibration_id)
    session.commit()
    return CalibrationRead.of(rec)


@router.post("/{calibration_id}/invols", response_model=InvolsResult, status_code=status.HTTP_201_CREATED,
             responses=responses(404))
def fresh_invols(calibration_id: CalibrationId, body: InvolsRamp, session: SessionDep) -> InvolsResult:
    """A fresh InvOLS for a new mount from a contact ramp against a rigid stop (the measured arrays).

    Fits the contact part (refused with the reason: too few points, no clear contact, a non-linear contact)
    and stores a new record: this one with the fitted InvOLS, its uncertainty and date and the force
    sensitivity K_eff·InvOLS, selected for its rig unless `select` is false. This record is left as it is.
    """
    if session.get(CalibrationRecord, calibration_id) is None:
        raise NotFound(f"calibration {calibration_id} does not exist")
    if len(body.x_p_m) != len(body.volts):
        raise Unprocessable(("body", "volts"), f"x_p_m has {len(body.x_p_m)} samples and volts {len(body.volts)}; "
                            "give one voltage per piezo position")
    try:
        fit = fit_invols(body.x_p_m, body.volts)
    except InvolsFitError as exc:
        raise Unprocessable(("body", "volts"), f"no InvOLS from this ramp: {exc}") from None
    measured_on = body.measured_on or _dt.datetime.now(_dt.timezone.utc).date()
    try:
        fresh = calibrations.with_fresh_invols(session, calibration_id, fit, measured_on, body.select)
    except ValueError as exc:  # the derived record is invalid (an InvOLS out of range)
        raise Unprocessable(("body", "volts"), f"the fitted InvOLS makes no valid record: {exc}") from None
    session.commit()
    return InvolsResult(
        calibration=CalibrationRead.of(fresh.record), derived_from=calibration_id,
        invols_m_per_v=fit.invols_m_per_v, invols_uncertainty_m_per_v=fit.uncertainty_m_per_v,
        previous_invols_m_per_v=fresh.previous_invols_m_per_v, previous_invols_source=fresh.previous_invols_source,
        invols_change_pct=fresh.change_pct, force_sensitivity_n_per_v=fresh.calibration.force_sensitivity_n_per_v,
        previous_force_sensitivity_n_per_v=fresh.previous.force_sensitivity_n_per_v,
        contact_position_m=fit.contact_position_m, free_level_v=fit.free_level_v, r_squared=fit.r_squared,
        slope_change=fit.slope_change, contact_points=fit.contact_points, total_points=fit.total_points)
