"""`fibril runs`: list and filter the runs of a running console, with their key results."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ..client import Console, ConsoleError
from . import _remote

STATUSES = ("pending", "running", "completed", "aborted", "failed", "interrupted")
# Key results in the order a reader scans them (display units in the names, as the API gives them).
# Step: overshoot and settling of the raw force against the command first, the paper's smoothed ones after.
KEY_ORDER = ("max_force_uN", "max_strain_pct", "hold_force_mean_uN", "creep_strain_end_pct", "overshoot_uN",
             "overshoot_pct", "rise_time_s", "settling_time_s", "settling_band_uN", "steady_state_error_uN",
             "smoothed_overshoot_uN", "smoothed_overshoot_pct", "smoothed_settling_time_2pct_s", "smoothed_window_ms")
CSV_FIRST = ("id", "sample_id", "sample_label", "kind", "status", "outcome", "controller_kind", "created_at",
             "started_at", "ended_at", "duration_s", "planned_s", "expected_ticks", "stored_ticks", "failure_reason")
TABLE_COLUMNS = (("id", "id"), ("sample_label", "sample"), ("kind", "kind"), ("status", "status"),
                 ("controller_kind", "controller"), ("started", "started (UTC)"), ("duration_s", "duration_s"),
                 ("stored_ticks", "ticks"), ("max_force_uN", "max_force_uN"), ("max_strain_pct", "max_strain_pct"),
                 ("failure_reason", "reason"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runs", help="list runs (the filters of GET /api/runs), newest first",
                       description="List the console's runs with their key results, newest first.")
    p.add_argument("--sample", metavar="LABEL|ID", help="runs of this sample (its exact label, or its id)")
    p.add_argument("--kind", choices=("step", "creep", "dma", "ramp", "relaxation", "cyclic"))
    p.add_argument("--status", choices=STATUSES)
    p.add_argument("--limit", type=int, default=200, help="at most this many (default 200, up to 1000)")
    p.add_argument("--offset", type=int, default=0, help="skip this many newest")
    _remote.add_output_args(p)
    _remote.add_server_args(p)
    p.set_defaults(func=run)


def flat(run: dict[str, Any]) -> dict[str, Any]:
    """One CSV row of a run: its fields, key results and protocol parameters (display units in the names)."""
    row = {k: v for k, v in run.items() if not isinstance(v, (dict, list))}
    row["sample_label"] = (run.get("sample") or {}).get("label")
    # What was run (the ticks stored: an aborted creep is its 313 ticks, not its planned days), and what was planned.
    row["duration_s"] = run["stored_ticks"] * run["period_s"]
    row["planned_s"] = run["expected_ticks"] * run["period_s"]
    row.update(run.get("key_results") or {})
    for k, v in (run.get("protocol") or {}).items():
        if k != "kind":
            row[f"protocol.{k}"] = v
    row["started"] = (run.get("started_at") or "")[:19].replace("T", " ")
    return row


def _sample_id(con: Console, ref: str) -> int:
    return int(ref) if ref.isdigit() else con.sample_id(ref)


def run(args: argparse.Namespace) -> int:
    try:
        with _remote.console(args) as con:
            sid = None if args.sample is None else _sample_id(con, args.sample)
            runs = con.runs(sample=sid, kind=args.kind, status=args.status, limit=args.limit, offset=args.offset)
    except ConsoleError as exc:
        return _remote.fail(exc.message)
    if args.json:
        print(json.dumps(runs, indent=2, ensure_ascii=False))
        return 0
    rows = [flat(r) for r in runs]
    if args.csv:
        protocol_cols = sorted({k for r in rows for k in r if k.startswith("protocol.")})
        cols = [c for c in _remote.union_keys(rows, (*CSV_FIRST, *KEY_ORDER)) if c not in protocol_cols and c != "started"]
        _remote.write_csv(rows, [*cols, *protocol_cols], sys.stdout)
    elif rows:
        _remote.write_table(rows, TABLE_COLUMNS, sys.stdout)
    else:
        print("no runs match", file=sys.stderr)
    return 0
