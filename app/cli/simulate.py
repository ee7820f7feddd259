"""`fibril simulate`: the paper's step experiment on the twin, offline and as fast as possible."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("simulate", help="simulate a force step on the twin with the paper's controllers")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise SystemExit("not built yet")
