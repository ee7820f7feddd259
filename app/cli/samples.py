"""`fibril samples`: list and filter the sample database of a running console."""

from __future__ import annotations

import argparse
import json
import sys

from ..client import ConsoleError
from . import _remote

KINDS = ("step", "creep", "dma", "ramp", "relaxation", "cyclic")
CSV_COLUMNS = ("id", "label", "species", "tissue", "donor_age", "diameter_nm", "length_um", "run_count",
               "created_at", "updated_at", "notes")
TABLE_COLUMNS = (("id", "id"), ("label", "label"), ("species", "species"), ("tissue", "tissue"),
                 ("donor_age", "age"), ("diameter_nm", "diameter_nm"), ("length_um", "length_um"), ("run_count", "runs"))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("samples", help="list samples (the filters of GET /api/samples)",
                       description="List the console's samples. Filters combine (all must match).")
    p.add_argument("--label", help="label contains this text (any case)")
    p.add_argument("--species", help="species, exactly (any case)")
    p.add_argument("--tissue", help="tissue, exactly (any case)")
    p.add_argument("--diameter-min-nm", type=float, metavar="NM", help="diameter at least [nm]")
    p.add_argument("--diameter-max-nm", type=float, metavar="NM", help="diameter at most [nm]")
    p.add_argument("--has-run-kind", choices=KINDS, help="only samples with a run of this kind")
    p.add_argument("--limit", type=int, default=200, help="at most this many (default 200, up to 1000)")
    p.add_argument("--offset", type=int, default=0, help="skip this many first")
    _remote.add_output_args(p)
    _remote.add_server_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        with _remote.console(args) as con:
            rows = con.samples(label=args.label, species=args.species, tissue=args.tissue,
                               diameter_min_nm=args.diameter_min_nm, diameter_max_nm=args.diameter_max_nm,
                               has_run_kind=args.has_run_kind, limit=args.limit, offset=args.offset)
    except ConsoleError as exc:
        return _remote.fail(exc.message)
    if args.json:
        print(json.dumps(rows, indent=2, ensure_ascii=False))
    elif args.csv:
        _remote.write_csv(rows, _remote.union_keys(rows, CSV_COLUMNS), sys.stdout)
    elif rows:
        _remote.write_table(rows, TABLE_COLUMNS, sys.stdout)
    else:
        print("no samples match", file=sys.stderr)
    return 0
