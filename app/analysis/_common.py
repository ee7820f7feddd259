"""Shared pieces of the run analyses: version, geometry, elongation, array checks, JSON conversion."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

ANALYSIS_VERSION = "4"
"""Version of the analysis definitions; bump when a stored result would come out differently.

4: every stress, modulus and compliance carries its first-order standard uncertainty (`uncertainty`); a creep
after a preload gives the force increment's J(t), the preload's continuing response subtracted (`preload`).
3: ramp runs are analysed (stress–strain, `tensile`); a ruptured run's analysis carries its rupture point.
"""


class AnalysisError(ValueError):
    """The record or the program does not allow this analysis (too short, no such segment, bad geometry)."""


def area_m2(diameter_m: float) -> float:
    """Cross-section A = πd²/4 [m²] of a fibril of diameter d [m]."""
    if not diameter_m > 0:
        raise AnalysisError("the sample's diameter must be positive")
    return math.pi * diameter_m ** 2 / 4.0


def check_geometry(diameter_m: float, length_m: float, kc_n_per_m: float) -> float:
    """Validate sample geometry and calibration; returns the area [m²]."""
    if not length_m > 0:
        raise AnalysisError("the sample's length must be positive")
    if not kc_n_per_m > 0:
        raise AnalysisError("the cantilever calibration Kc must be positive")
    return area_m2(diameter_m)


def as_arrays(
    t_s: ArrayLike, f_n: ArrayLike, x_p_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The three record columns as float arrays of one length, times increasing."""
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(f_n, dtype=float)
    x = np.asarray(x_p_m, dtype=float)
    if t.ndim != 1 or t.shape != f.shape or t.shape != x.shape:
        raise AnalysisError("t_s, f_n and x_p_m must be 1-D arrays of one length")
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise AnalysisError("the record needs at least two samples in increasing time")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(x))):
        raise AnalysisError("the record holds non-finite force or position values")
    return t, f, x


def elongation_m(f_n: NDArray[np.float64], x_p_m: NDArray[np.float64], kc_n_per_m: float) -> NDArray[np.float64]:
    """Fibril elongation X = x_p − F/K_c [m] (piezo position minus cantilever deflection), up to a constant."""
    return x_p_m - f_n / kc_n_per_m


def local_value(t: NDArray[np.float64], y: NDArray[np.float64], at_s: float, half_width_s: float) -> float | None:
    """Value of y at `at_s` from a straight-line fit over |t − at_s| ≤ half_width_s (None if under 2 samples)."""
    sel = np.abs(t - at_s) <= half_width_s
    if np.count_nonzero(sel) < 2:
        return None
    tt = t[sel] - at_s
    if np.ptp(tt) == 0:
        return float(np.mean(y[sel]))
    slope, intercept = np.polyfit(tt, y[sel], 1)
    return float(intercept)


def to_jsonable(value: Any) -> Any:
    """Plain JSON types (dict, list, float, int, str, bool, None) from dataclasses, tuples and numpy values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
