"""The whole-record results and the loop-timing figures of a finished run, from its stored ticks (SI units)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..analysis import record_figures
from ..loop import COL


def timing_figures(rows: NDArray[np.float64], period_s: float) -> dict[str, Any]:
    """Lateness of the loop over a run: p50/p99/p99.9/max [s] and ticks later than one period."""
    late = rows[:, COL["late_s"]]
    if late.size == 0:
        return {"ticks": 0}
    return {
        "ticks": int(late.size),
        "lateness_p50_s": float(np.percentile(late, 50)),
        "lateness_p99_s": float(np.percentile(late, 99)),
        "lateness_p999_s": float(np.percentile(late, 99.9)),
        "lateness_max_s": float(np.max(late)),
        "ticks_late_over_period": int(np.count_nonzero(late > period_s)),
    }


def run_results(rows: NDArray[np.float64]) -> dict[str, Any]:
    """The whole-record figures of a run's ticks, as the start of its stored results (`app.analysis.RunResults`)."""
    figures = record_figures(rows[:, COL["f_n"]], rows[:, COL["strain"]], rows[:, COL["f_cmd_n"]])
    return figures.model_dump(exclude_none=True)
