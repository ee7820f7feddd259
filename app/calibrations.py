"""Calibration records in the database: add, list, select one per rig, and read the selected one."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from hardware import Calibration

from .errors import NotFound
from .storage.models import CalibrationRecord


def add(s: Session, cal: Calibration, select_it: bool = False) -> CalibrationRecord:
    """Store a record; optionally make it the one in use for its rig."""
    rec = CalibrationRecord(rig_name=cal.rig_name, calibrated_on=cal.calibrated_on, kc_n_per_m=cal.kc_n_per_m,
                            document=cal.model_dump(mode="json"), selected=False)
    s.add(rec)
    s.flush()
    if select_it:
        choose(s, rec.id)
    return rec


def choose(s: Session, record_id: int) -> CalibrationRecord:
    """Make `record_id` the selected record of its rig (and no other)."""
    rec = s.get(CalibrationRecord, record_id)
    if rec is None:
        raise NotFound(f"calibration {record_id} does not exist")
    s.execute(update(CalibrationRecord).where(CalibrationRecord.rig_name == rec.rig_name).values(selected=False))
    rec.selected = True
    s.flush()
    return rec


def selected(s: Session, rig_name: str) -> tuple[int, Calibration] | None:
    """The selected record of a rig, with its id, or None."""
    rec = s.scalars(select(CalibrationRecord).where(CalibrationRecord.rig_name == rig_name,
                                                    CalibrationRecord.selected.is_(True))).first()
    if rec is None:
        return None
    return rec.id, Calibration.model_validate(rec.document)


def snapshot(s: Session, rig_name: str, rig_info: dict[str, Any]) -> tuple[float, dict[str, Any]]:
    """(K_c [N/m] for strain and stress, the calibration snapshot a run stores) for the rig in use.

    The selected record wins; a twin without one reports its own model's K_c as the calibration.
    """
    chosen = selected(s, rig_name)
    if chosen is not None:
        rid, cal = chosen
        return cal.kc_n_per_m, {"source": "record", "id": rid, **cal.model_dump(mode="json")}
    kc = rig_info.get("kc_n_per_m")
    if kc is None:
        cal_info = rig_info.get("calibration") or {}
        kc = cal_info.get("kc_n_per_m")
    if kc is None:
        raise NotFound(f"rig {rig_name!r} has no selected calibration record")
    return float(kc), {"source": f"{rig_info.get('backend', 'rig')} model", "rig_name": rig_name, "kc_n_per_m": float(kc)}
