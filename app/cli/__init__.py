"""`fibril` command line: one module per subcommand, each with `register(subparsers)`."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# Before numpy loads: no BLAS worker pool. `fibril serve` puts the console's threads on
# SCHED_FIFO, and a pool spinning for work at that priority does not yield its core (see
# app.loop.process.SINGLE_THREADED_NUMERICS); the console's matrices are small anyway.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# Each module defines register(subparsers) that adds its subcommand and sets `func`.
_COMMANDS = (
    "app.cli.simulate",
    "app.cli.serve",
    "app.cli.calibration",
    "app.cli.rig",
    "app.cli.schema",
    "app.cli.run",
    "app.cli.samples",
    "app.cli.runs",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fibril", description="Force-controlled tensile tests of single fibrils.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `fibril` console script."""
    args = build_parser().parse_args(argv)
    code = args.func(args)
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
