"""Calibration records in the database: add, list, select one per rig, and read the selected one."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from hardware import Calibration
from hardware.invols import InvolsFit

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

    The selected record wins (its K_eff, which is K_c without a load-position correction); a twin without
    one reports its own model's K_c as the calibration.
    """
    chosen = selected(s, rig_name)
    if chosen is not None:
        rid, cal = chosen
        # K_eff (K_c with the load-position correction) is the stiffness the fibril pulls against.
        return cal.kc_effective_n_per_m, {"source": "record", "id": rid, **cal.model_dump(mode="json"),
                                          "kc_effective_n_per_m": cal.kc_effective_n_per_m,
                                          "force_relative_uncertainty": cal.force_relative_uncertainty()}
    kc = rig_info.get("kc_n_per_m")
    if kc is None:
        cal_info = rig_info.get("calibration") or {}
        kc = cal_info.get("kc_n_per_m")
    if kc is None:
        raise NotFound(f"rig {rig_name!r} has no selected calibration record")
    return float(kc), {"source": f"{rig_info.get('backend', 'rig')} model", "rig_name": rig_name, "kc_n_per_m": float(kc)}


@dataclass(frozen=True)
class FreshInvols:
    """A record derived with a fresh InvOLS, and how it compares with the one it came from."""

    record: CalibrationRecord
    previous: Calibration
    calibration: Calibration
    previous_invols_m_per_v: float
    previous_invols_source: str  # "record" or "implied by force sensitivity / K_eff"

    @property
    def change_pct(self) -> float:
        """Change of InvOLS against the previous record's [%]."""
        return 100.0 * (self.calibration.invols_m_per_v or 0.0) / self.previous_invols_m_per_v - 100.0


def previous_invols(cal: Calibration) -> tuple[float, str]:
    """The record's InvOLS [m/V], or for a record without one the InvOLS its force sensitivity implies."""
    if cal.invols_m_per_v is not None:
        return cal.invols_m_per_v, "record"
    return cal.force_sensitivity_n_per_v / cal.kc_effective_n_per_m, "implied by force sensitivity / K_eff"


def with_fresh_invols(s: Session, record_id: int, fit: InvolsFit, measured_on: _dt.date,
                      select_it: bool = True) -> FreshInvols:
    """Store a new record: `record_id`'s with the fitted InvOLS, dated `measured_on`; select it (default).

    Records are never changed: the new one names the one it was derived from in `derived_from_record`.
    """
    rec = s.get(CalibrationRecord, record_id)
    if rec is None:
        raise NotFound(f"calibration {record_id} does not exist")
    old = Calibration.model_validate(rec.document)
    new = old.with_invols(fit.invols_m_per_v, fit.uncertainty_m_per_v, measured_on, fit.describe(),
                          derived_from_record=record_id)
    prev, source = previous_invols(old)
    stored = add(s, new, select_it)
    return FreshInvols(stored, old, new, prev, source)
