"""/api/calibrations: dated calibration records per rig; one selected per rig for new runs."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, status
from pydantic import AfterValidator
from sqlalchemy import select

from hardware import Calibration

from .. import calibrations
from ..errors import NotFound
from ..storage.models import CalibrationRecord
from ..text import single_line
from .deps import SessionDep
from .problems import DB_ID_MAX, responses
from .schemas import CalibrationRead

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
