"""`fibril rig check`: connect to a rig, read a few ticks, report link timing and calibration, disconnect.
`fibril rig invols`: a fresh InvOLS for a new mount from a contact ramp (CSV), stored as a new calibration record."""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from hardware import LinkChecking, Rig, RigError
from hardware.calibration import Calibration

from ..units import MS_PER_S, UM_PER_M, UN_PER_N


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("rig", help="rig utilities", description="Rig utilities.")
    rsub = p.add_subparsers(dest="rig_command", required=True)
    c = rsub.add_parser(
        "check",
        help="connect, read a few ticks, report link timing and calibration, disconnect",
        description="Run before a test: connects to the rig, holds the piezo where it is for a few ticks, "
        "reports the link's timing against the loop period and the calibration in use, and disconnects. "
        "Exit code 0: ready; 1: the rig or its link is not fit for the loop; 2: bad arguments.",
    )
    c.add_argument("--backend", choices=["sim", "gcs", "daq", "pi_daq"], default="sim", help="rig backend (default sim)")
    c.add_argument("--calibration", type=Path, help="calibration record (JSON) for gcs, daq and pi_daq rigs")
    c.add_argument("--settings", type=Path, help="backend settings (JSON of GcsSettings, DaqSettings or PiDaqSettings)")
    c.add_argument("--period-s", type=float, default=None, help="loop period to check against [s] (default: the backend's, 1 ms)")
    c.add_argument("--ticks", type=int, default=200, help="ticks to time (default 200)")
    c.add_argument("--host", help="gcs: controller address (TCP/IP)")
    c.add_argument("--port", type=int, help="gcs: controller TCP port")
    c.add_argument("--serial-port", help="gcs: serial device (RS-232 or USB virtual COM port)")
    c.add_argument("--axis", help="gcs: piezo axis")
    c.add_argument("--force-channel", type=int, help="gcs: input signal channel of the force sensor")
    c.add_argument("--device", help="daq: NI-DAQmx device name")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=run)
    i = rsub.add_parser(
        "invols",
        help="fit a fresh InvOLS from a contact ramp (CSV) and store it as a new calibration record",
        description="Fits the deflection sensitivity InvOLS = dx_p/dV of the contact part of a ramp against a rigid "
        "stop (CSV with columns x_p_m,volts: closed-loop piezo position [m] and force-sensor output [V]) and stores "
        "a new calibration record: the rig's selected one (or --calibration ID) with the fresh InvOLS, its date and "
        "the force sensitivity K_eff*InvOLS, selected for the rig. Prints the fit and the change against the "
        "previous InvOLS. Exit code 0: stored (or fitted, --dry-run); 1: the ramp gives no trustworthy InvOLS; "
        "2: bad arguments or file.",
    )
    i.add_argument("file", type=Path, help="CSV of the ramp with a header line naming x_p_m and volts")
    i.add_argument("--calibration", type=int, metavar="ID", help="derive from this record (default: the rig's selected one)")
    i.add_argument("--rig-name", help="rig whose selected record to use (default FIBRIL_RIG_NAME, 'twin')")
    i.add_argument("--measured-on", type=_dt.date.fromisoformat, metavar="YYYY-MM-DD", help="date of the ramp (default today, UTC)")
    i.add_argument("--no-select", action="store_true", help="store the new record without selecting it")
    i.add_argument("--dry-run", action="store_true", help="fit and print only; store nothing")
    i.add_argument("--data-dir", type=Path, help="data directory (FIBRIL_DATA_DIR)")
    i.set_defaults(func=invols)


def _settings_doc(args: argparse.Namespace) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(args.settings.read_text()) if args.settings else {}
    flags = {
        "host": args.host,
        "port": args.port,
        "serial_port": args.serial_port,
        "axis": args.axis,
        "force_channel": args.force_channel,
        "device": args.device,
    }
    doc.update({k: v for k, v in flags.items() if v is not None})
    if args.serial_port and "interface" not in doc:
        doc["interface"] = "serial"
    if args.period_s is not None:
        doc["period_s"] = args.period_s
    return doc


def build_rig(args: argparse.Namespace) -> Rig:
    """The rig the arguments name (not opened)."""
    if args.backend == "sim":
        from hardware.sim import SimulatedRig, TwinParams

        return SimulatedRig(TwinParams(period_s=args.period_s or 1e-3))
    if args.calibration is None:
        raise SystemExit(f"fibril rig check: a {args.backend} rig needs --calibration FILE.json")
    cal = Calibration.model_validate_json(args.calibration.read_text())
    doc = _settings_doc(args)
    if args.backend == "gcs":
        from hardware.gcs import GcsRig, GcsSettings

        doc["check_link_on_open"] = False  # timed below, after the first readings are shown
        return GcsRig(GcsSettings.model_validate(doc), cal)
    if args.backend == "pi_daq":
        from hardware.pi_daq import PiDaqRig, PiDaqSettings

        # PiDaqSettings nests the controller's link under "gcs" and the card under "daq": the flags go there.
        nested: dict[str, Any] = json.loads(args.settings.read_text()) if args.settings else {}
        gcs, daq = nested.setdefault("gcs", {}), nested.setdefault("daq", {})
        gcs.update({k: doc[k] for k in ("host", "port", "serial_port", "axis", "interface") if k in doc})
        daq.update({k: doc[k] for k in ("device", "period_s") if k in doc})
        return PiDaqRig(PiDaqSettings.model_validate(nested), cal)
    from hardware.daq import DaqRig, DaqSettings

    doc.pop("host", None)
    return DaqRig(DaqSettings.model_validate(doc), cal)


def _time_ticks(rig: Rig, ticks: int) -> dict[str, float]:
    """Per-tick read+command time of a rig without its own check (the twin) [s]."""
    _, x = rig.read()
    times = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        rig.read()
        rig.command(x)
        times.append(time.perf_counter() - t0)
    times.sort()
    return {
        "ticks": ticks,
        "median_s": times[len(times) // 2],
        "p99_s": times[min(len(times) - 1, math.ceil(0.99 * len(times)) - 1)],
        "max_s": times[-1],
    }


def check(rig: Rig, ticks: int, period_s: float | None) -> dict[str, Any]:
    """Open, read, time, describe, close; the report (with 'ok' and 'problem')."""
    period = period_s or rig.period_s
    report: dict[str, Any] = {"backend": rig.backend, "period_s": period, "ok": False, "problem": None}
    try:
        rig.open()
        try:
            readings = []
            for _ in range(5):
                f, x = rig.read()
                rig.command(x)
                readings.append({"force_uN": f * UN_PER_N, "position_um": x * UM_PER_M})
            report["readings"] = readings
            try:
                if isinstance(rig, LinkChecking):
                    report["link"] = rig.check_link(period_s=period, ticks=ticks).model_dump()
                else:
                    report["link"] = _time_ticks(rig, ticks)
                report["ok"] = True
            except RigError as exc:
                report["problem"] = str(exc)
                stats = rig.link_check if isinstance(rig, LinkChecking) else None
                report["link"] = stats.model_dump() if stats is not None else None
            report["describe"] = rig.describe()
            budget = getattr(getattr(rig, "settings", None), "link_budget", None)
            stats = rig.link_check if isinstance(rig, LinkChecking) else None
            if budget and stats is not None and not getattr(rig, "paced_by_hardware", False):
                # a link the host paces: the shortest period its p99 tick fits in (a DAQ's clock sets its own)
                report["fastest_period_s"] = stats.fastest_period_s(budget)
        finally:
            rig.stop()
            rig.close()
    except RigError as exc:
        report["problem"] = str(exc)
    return report


def _print(report: dict[str, Any]) -> None:
    d = report.get("describe", {})
    print(f"backend: {report['backend']}")
    for key in ("controller", "address"):
        if d.get(key):
            print(f"{key}: {d[key]}")
    if "io" in d:
        print(f"device: {d['io']}")
        print(f"paced by the DAQ sample clock: {d.get('paced_by_hardware')}, late ticks: {d.get('late_ticks')}")
    if "limits" in d:
        lim = d["limits"]
        print(f"travel: {lim['x_min_m'] * UM_PER_M:.3f} .. {lim['x_max_m'] * UM_PER_M:.3f} um")
    if "calibration" in d:
        print(f"calibration: {Calibration.model_validate(d['calibration']).summary()}")
    elif report["backend"] == "sim":
        print(f"calibration: simulated twin, Kc = {d['twin']['kc_n_per_m']} N/m")
    for r in report.get("readings", []):
        print(f"  force {r['force_uN']:+.4f} uN   position {r['position_um']:.4f} um")
    link = report.get("link")
    if link:
        print(
            f"link per tick: {link['median_s'] * MS_PER_S:.3f} ms median, {link['p99_s'] * MS_PER_S:.3f} ms p99, "
            f"{link['max_s'] * MS_PER_S:.3f} ms max over {link['ticks']} ticks (period {report['period_s'] * MS_PER_S:.3f} ms)"
        )
    fastest = report.get("fastest_period_s")
    if fastest:
        print(f"fastest loop on this link: a period of {fastest * MS_PER_S:.3f} ms ({1.0 / fastest:.0f} Hz), "
              f"the p99 tick within the link budget")
    if report["ok"]:
        print(f"ready for a {1.0 / report['period_s']:.0f} Hz loop")
    else:
        print(f"NOT READY: {report['problem']}")


def run(args: argparse.Namespace) -> int:
    try:
        rig = build_rig(args)
    except (ValidationError, ValueError, OSError) as exc:
        print(f"fibril rig check: {exc}", file=sys.stderr)
        return 2
    report = check(rig, args.ticks, args.period_s)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print(report)
    return 0 if report["ok"] else 1


def read_ramp(path: Path) -> tuple[list[float], list[float]]:
    """The x_p_m and volts columns of a ramp CSV (a header line names them; other columns are ignored)."""
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        names = [n.strip() for n in reader.fieldnames or []]
        missing = [c for c in ("x_p_m", "volts") if c not in names]
        if missing:
            raise ValueError(f"{path}: the header line must name x_p_m and volts (missing {', '.join(missing)}; found {names})")
        reader.fieldnames = names
        xs, vs = [], []
        for line, row in enumerate(reader, start=2):
            try:
                xs.append(float(row["x_p_m"]))
                vs.append(float(row["volts"]))
            except (TypeError, ValueError):
                raise ValueError(f"{path}:{line}: not a number in x_p_m or volts: {row.get('x_p_m')!r}, {row.get('volts')!r}") from None
    return xs, vs


def invols(args: argparse.Namespace) -> int:
    from hardware.invols import InvolsFitError, fit_invols

    from .. import calibrations
    from ..errors import NotFound
    from ..storage.models import CalibrationRecord
    from .calibration import _sessions
    from .serve import _settings

    try:
        xs, vs = read_ramp(args.file)
    except (OSError, ValueError, csv.Error) as exc:
        print(f"fibril: {exc}", file=sys.stderr)
        return 2
    try:
        fit = fit_invols(xs, vs)
    except InvolsFitError as exc:
        print(f"fibril: no InvOLS from {args.file}: {exc}", file=sys.stderr)
        return 1
    rig_name = args.rig_name or _settings(args).rig_name
    with _sessions(args)() as s:
        if args.calibration is not None:
            rec = s.get(CalibrationRecord, args.calibration)
            if rec is None:
                print(f"fibril: calibration {args.calibration} does not exist", file=sys.stderr)
                return 2
            source_id = rec.id
        else:
            chosen = calibrations.selected(s, rig_name)
            if chosen is None:
                print(f"fibril: rig {rig_name!r} has no selected calibration record; name one with --calibration ID "
                      "or add one with `fibril calibration add FILE --select`", file=sys.stderr)
                return 2
            source_id = chosen[0]
        rec = s.get(CalibrationRecord, source_id)
        assert rec is not None
        old = Calibration.model_validate(rec.document)
        prev, prev_source = calibrations.previous_invols(old)
        print(f"InvOLS {fit.invols_m_per_v * 1e9:.5g} ± {fit.uncertainty_m_per_v * 1e9:.2g} nm/V "
              f"({100 * fit.relative_uncertainty:.2g} %), R^2 = {fit.r_squared:.6f}, slope change {100 * fit.slope_change:.2g} %, "
              f"{fit.contact_points} of {fit.total_points} points in contact from x_p = {fit.contact_position_m * UM_PER_M:.4g} um, "
              f"free lever at {fit.free_level_v:+.4g} V (force offset in the record {old.force_offset_v:+.4g} V)")
        change = 100.0 * fit.invols_m_per_v / prev - 100.0
        where = f"calibration {source_id}" + ("" if prev_source == "record" else f", {prev_source}")
        print(f"previous InvOLS {prev * 1e9:.5g} nm/V ({where}): change {change:+.3g} %")
        if args.dry_run:
            return 0
        measured_on = args.measured_on or _dt.datetime.now(_dt.timezone.utc).date()
        try:
            fresh = calibrations.with_fresh_invols(s, source_id, fit, measured_on, not args.no_select)
        except (NotFound, ValueError) as exc:
            print(f"fibril: the fitted InvOLS makes no valid record: {exc}", file=sys.stderr)
            return 1
        s.commit()
        new = fresh.calibration
        print(f"force sensitivity {new.force_sensitivity_n_per_v * UN_PER_N:.5g} uN/V "
              f"(was {old.force_sensitivity_n_per_v * UN_PER_N:.5g} uN/V)"
              + (f", u(F)/F = {100 * u:.2g} %" if (u := new.force_relative_uncertainty()) is not None else ""))
        print(f"calibration {fresh.record.id} for rig {fresh.record.rig_name!r} ({fresh.record.calibrated_on}), "
              f"derived from {source_id}" + (", selected" if fresh.record.selected else ""))
    return 0
