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


EXIT_BROKEN_PIPE = 141
"""Exit status when the reader of our output went away (128 + SIGPIPE, as a shell reports a writer killed so)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `fibril` console script.

    Output to a pipe whose reader has gone (`fibril runs --csv | head`) ends the command quietly: no
    traceback, exit status `EXIT_BROKEN_PIPE`.
    """
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
        sys.stdout.flush()
    except BrokenPipeError:
        # Whatever is still buffered would fail again at exit: stdout now writes to nothing.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
