"""Results and loop-timing figures of a finished run, computed from its stored ticks (SI units)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller import step_metrics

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


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (np.floating,)):
        return _clean(float(value))
    return value


def run_results(kind: str, protocol: dict[str, Any], rows: NDArray[np.float64]) -> dict[str, Any]:
    """Key results of a run by kind: step metrics for steps, raw figures for the others."""
    if rows.shape[0] == 0:
        return {}
    t = rows[:, COL["t_s"]]
    f = rows[:, COL["f_n"]]
    r = rows[:, COL["f_cmd_n"]]
    strain = rows[:, COL["strain"]]
    out: dict[str, Any] = {
        "max_force_n": float(np.max(f)),
        "max_strain": float(np.max(strain)),
        "final_force_n": float(np.mean(f[-max(1, len(f) // 100):])),
        "final_strain": float(np.mean(strain[-max(1, len(f) // 100):])),
        "force_error_rms_n": float(np.sqrt(np.mean((r - f) ** 2))),
    }
    if kind == "step":
        step_at = float(protocol["step_at_s"])
        if t[-1] > step_at and np.count_nonzero(t >= step_at) >= 10 and np.any(t < step_at):
            # The call `app.analysis.step` makes too (its default windows; the program's command is the
            # stored one): results["step"] and results["analysis"]["metrics"] are one set of figures.
            m = step_metrics(t, f, r, step_at)
            out["step"] = m.as_dict()
            pre = t < step_at
            out["step"]["strain_init"] = float(np.mean(strain[pre][-200:]))
            out["step"]["strain_final"] = float(np.mean(strain[-max(1, len(t) // 10):]))
    elif kind == "creep":
        hold_start = float(protocol["preload_s"]) + float(protocol["ramp_s"])
        hold = (t >= hold_start) & (t < hold_start + float(protocol["hold_s"]))
        if hold.any():
            out["creep"] = {
                "hold_force_mean_n": float(np.mean(f[hold])),
                "strain_hold_start": float(strain[hold][0]),
                "strain_hold_end": float(strain[hold][-1]),
            }
    return _clean(out)
