"""Shared pieces of the subcommands that talk to a running console: --server/--token, tables, CSV."""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from collections.abc import Mapping, Sequence
from typing import IO, Any

from ..client import Console

DEFAULT_URL = "http://127.0.0.1:8000"


def add_server_args(p: argparse.ArgumentParser) -> None:
    """--server and --token, defaulting to FIBRIL_URL and FIBRIL_API_TOKEN."""
    p.add_argument("--server", default=os.environ.get("FIBRIL_URL", DEFAULT_URL), metavar="URL",
                   help=f"console address (default FIBRIL_URL or {DEFAULT_URL})")
    p.add_argument("--token", default=os.environ.get("FIBRIL_API_TOKEN"),
                   help="API token if the console has one (default FIBRIL_API_TOKEN; the variable keeps it out of `ps`)")


def add_output_args(p: argparse.ArgumentParser) -> None:
    """--json / --csv (default: a table)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--json", action="store_true", help="print the API's JSON (for scripts)")
    g.add_argument("--csv", action="store_true", help="print CSV with display units in the column names (for spreadsheets)")


def console(args: argparse.Namespace) -> Console:
    """A client for --server with --token."""
    return Console(args.server, token=args.token or None)


def fail(message: str, code: int = 2) -> int:
    """Print `fibril: message` to stderr; returns `code`."""
    print(f"fibril: {message}", file=sys.stderr)
    return code


def cell(value: Any, exact: bool = False) -> str:
    """A value as text for a table cell (floats to 4 significant digits) or, `exact`, a CSV cell (every digit)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if exact else f"{value:.4g}"
    if isinstance(value, (dict, list)):
        return json.dumps(value, ensure_ascii=False)
    return str(value)


def write_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], out: IO[str]) -> None:
    """CSV with a header line; missing values are empty."""
    w = csv.writer(out, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([cell(r.get(c), exact=True) for c in columns])


def write_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str]], out: IO[str],
                max_width: int = 40) -> None:
    """An aligned text table of `columns` (key, heading); numbers right-aligned, long text cut."""
    texts = [[cell(r.get(k)) for k, _ in columns] for r in rows]
    texts = [[t if len(t) <= max_width else t[: max_width - 1] + "…" for t in row] for row in texts]
    widths = [max([len(h), *(len(row[i]) for row in texts)]) for i, (_, h) in enumerate(columns)]
    numeric = [all(_is_number(r.get(k)) for r in rows) for k, _ in columns]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.rjust(w) if num else c.ljust(w) for c, w, num in zip(cells, widths, numeric)).rstrip()

    out.write(line([h for _, h in columns]) + "\n")
    for row in texts:
        out.write(line(row) + "\n")


def _is_number(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))


def union_keys(rows: Sequence[Mapping[str, Any]], first: Sequence[str] = ()) -> list[str]:
    """Every key in `rows`, `first` ones first, then in order of first appearance."""
    seen = dict.fromkeys(first)
    for r in rows:
        seen.update(dict.fromkeys(r))
    return list(seen)
