"""`fibril calibration add|list`: calibration records in the console's database, without a running console.

A real rig's console refuses to start without a selected record, so the record is added here first.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pydantic import ValidationError
from sqlalchemy.orm import Session, sessionmaker


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("calibration", help="add or list the rig calibration records in the database")
    cal = p.add_subparsers(dest="calibration_command", required=True)
    add = cal.add_parser("add", help="store a calibration record (JSON file, SI units)")
    add.add_argument("file", type=Path, help="JSON file of the record (fields of hardware.Calibration)")
    add.add_argument("--select", action="store_true", help="use it for every new run on its rig")
    add.add_argument("--data-dir", type=Path, help="data directory (FIBRIL_DATA_DIR)")
    add.set_defaults(func=add_record)
    ls = cal.add_parser("list", help="list the records, newest calibration first")
    ls.add_argument("--rig-name", help="only this rig's records")
    ls.add_argument("--data-dir", type=Path, help="data directory (FIBRIL_DATA_DIR)")
    ls.set_defaults(func=list_records)


def _sessions(args: argparse.Namespace) -> sessionmaker[Session]:
    from ..cli.serve import _settings
    from ..storage.db import make_engine, make_session_factory, upgrade

    settings = _settings(args)
    url = settings.resolved_database_url
    if url.startswith("sqlite"):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(url)
    return make_session_factory(make_engine(url))


def add_record(args: argparse.Namespace) -> int:
    from hardware import Calibration

    from .. import calibrations

    try:
        record = Calibration.model_validate(json.loads(args.file.read_text()))
    except (OSError, json.JSONDecodeError) as exc:
        print(f"fibril: cannot read {args.file}: {exc}", file=sys.stderr)
        return 2
    except ValidationError as exc:
        for e in exc.errors():
            print(f"fibril: {args.file}: {'.'.join(str(p) for p in e['loc'])}: {e['msg']}", file=sys.stderr)
        return 2
    with _sessions(args)() as s:
        rec = calibrations.add(s, record, args.select)
        s.commit()
        print(f"calibration {rec.id} for rig {rec.rig_name!r} ({rec.calibrated_on}, K_c {rec.kc_n_per_m:g} N/m)"
              + (", selected" if rec.selected else ""))
    return 0


def list_records(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from ..storage.models import CalibrationRecord

    with _sessions(args)() as s:
        q = select(CalibrationRecord).order_by(CalibrationRecord.calibrated_on.desc(), CalibrationRecord.id.desc())
        if args.rig_name:
            q = q.where(CalibrationRecord.rig_name == args.rig_name)
        for r in s.scalars(q).all():
            mark = "*" if r.selected else " "
            invols = r.document.get("invols_m_per_v")
            inv = f"  InvOLS {invols * 1e9:.4g} nm/V" if isinstance(invols, (int, float)) else ""
            print(f"{mark} {r.id:4d}  {r.rig_name:<20} {r.calibrated_on}  K_c {r.kc_n_per_m:g} N/m  {r.document.get('kc_method', '')}{inv}")
    return 0
