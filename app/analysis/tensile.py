"""Tensile analysis of a ramp (to rupture): stress–strain, toe, modulus, yield, strength, break, toughness.

Definitions (docs/analysis.md, Ramp):

- strain ε = (X − X_0)/L0 with X = x_p − F/K_c and X_0 its value at the record's first sample
  (the run's zero reference); stress σ = F/A, A = πd²/4;
- the loading curve: the samples from the start of the program's ramp segment (the whole record
  when it has none) to the break;
- the break (a run that ended ruptured): the tick of the largest force among the rupture
  detector's tick and the `RUPTURE_WINDOW_TICKS` − 1 before it (`rupture_point`); never a tick
  after the detector's. Without a rupture the record's end is not a break;
- linear modulus E: the steepest least-squares line σ = E ε + b over windows of one strain width
  w (`fit_width_fraction` of the loading curve's strain span up to the ultimate stress) slid along
  the curve below the ultimate stress in steps of w/20; its R² is reported;
- toe region: from zero strain to ε_toe = −b/E, where the modulus line meets zero stress;
- yield: 0.2 % offset. The inelastic strain p = ε − (σ − b)/E, smoothed over `smooth_ticks`
  ticks, first reaches `YIELD_OFFSET` after the fit window's start (linear interpolation between
  samples); None when it does not before the break;
- ultimate tensile strength: the largest stress up to the break (up to the record's end without
  a rupture, a lower bound then); strain at break and stress at break: those of the break tick;
- toughness: ∫σ dε (trapezoids, record order) from the first sample to the break [J/m³].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller import Program, Ramp

from ._common import ANALYSIS_VERSION, AnalysisError, as_arrays, check_geometry, elongation_m, to_jsonable

YIELD_OFFSET = 0.002
"""Offset strain of the yield criterion (0.2 %)."""

MIN_STRAIN_SPAN = 1e-6
"""A loading curve spanning less strain than this has no modulus to fit."""

RUPTURE_WINDOW_TICKS = 10
"""The break is the largest force among the detector's tick and the ticks just before it, this many in all."""


@dataclass(frozen=True)
class RupturePoint:
    """Where the fibril broke: the tick of the largest force in the detector's window (SI units)."""

    seq: int
    """the tick at which the rupture detector fired"""
    detected_t_s: float
    break_seq: int
    """the tick of the break (largest force in the window ending at `seq`)"""
    t_s: float
    force_n: float
    strain: float | None
    """at the break tick (None without the sample's length)"""


def record_strain(f_n: NDArray[np.float64], x_p_m: NDArray[np.float64], kc_n_per_m: float,
                  length_m: float) -> NDArray[np.float64]:
    """ε = (X − X_0)/L0, X = x_p − F/K_c, zero at the record's first sample."""
    x_el = elongation_m(f_n, x_p_m, kc_n_per_m)
    return (x_el - x_el[0]) / length_m


def rupture_point(t_s: ArrayLike, f_n: ArrayLike, strain: ArrayLike | None, seq: int) -> RupturePoint:
    """The break of a run whose rupture detector fired at tick `seq`: the one place its force and strain are made."""
    t_s, f_n = np.asarray(t_s, dtype=np.float64), np.asarray(f_n, dtype=np.float64)
    eps = None if strain is None else np.asarray(strain, dtype=np.float64)
    if t_s.size == 0 or t_s.shape != f_n.shape or (eps is not None and eps.shape != t_s.shape):
        raise AnalysisError("no ticks, or columns of different lengths: no rupture point")
    seq = min(max(int(seq), 0), t_s.size - 1)
    lo = max(0, seq - RUPTURE_WINDOW_TICKS + 1)
    j = lo + int(np.argmax(f_n[lo:seq + 1]))
    return RupturePoint(
        seq=seq, detected_t_s=float(t_s[seq]), break_seq=j, t_s=float(t_s[j]), force_n=float(f_n[j]),
        strain=None if eps is None else float(eps[j]),
    )


@dataclass(frozen=True)
class ModulusFit:
    """The modulus line σ = E ε + b over one strain window."""

    modulus_pa: float
    intercept_pa: float
    r2: float
    strain_from: float
    strain_to: float
    n_points: int


@dataclass(frozen=True)
class TensileResult:
    """Stress–strain figures of a ramp run (SI units; strain as a fraction)."""

    analysis_version: str
    diameter_m: float
    length_m: float
    area_m2: float
    kc_n_per_m: float
    ruptured: bool
    loading_from_s: float
    fit_width_strain: float
    modulus_pa: float
    modulus_intercept_pa: float
    modulus_r2: float
    modulus_fit_strain: tuple[float, float]
    modulus_fit_points: int
    toe_strain: float
    yield_offset_strain: float
    yield_strain: float | None
    yield_stress_pa: float | None
    ultimate_stress_pa: float
    ultimate_strain: float
    strain_at_break: float | None
    stress_at_break_pa: float | None
    toughness_j_per_m3: float | None
    rupture: RupturePoint | None
    n_points: int
    warnings: tuple[str, ...] = field(default=())

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = to_jsonable(self)
        return out


def loading_start_s(program: Program) -> float:
    """Start [s] of the program's first ramp segment (0 when it has none)."""
    for seg, start in zip(program.segments, program.starts):
        if isinstance(seg, Ramp) and seg.end_value() > seg.at(0.0):
            return float(start)
    return 0.0


def steepest_window(strain: NDArray[np.float64], stress: NDArray[np.float64], width: float,
                    min_points: int = 10) -> ModulusFit:
    """The least-squares line of largest slope over windows [lo, lo + width) of strain, lo slid in steps of width/20."""
    order = np.argsort(strain, kind="stable")
    e, s = strain[order], stress[order]
    if e.size < min_points or not width > 0 or e[-1] - e[0] < width:
        raise AnalysisError("the loading curve spans too little strain for a modulus fit")
    # Centred sums (cumulative, so each window's sums are two look-ups) keep the differences exact enough.
    e_c, s_c = e - e.mean(), s - s.mean()
    zero = np.zeros(1)
    c1 = np.concatenate([zero, np.cumsum(e_c)])
    c2 = np.concatenate([zero, np.cumsum(s_c)])
    c11 = np.concatenate([zero, np.cumsum(e_c * e_c)])
    c12 = np.concatenate([zero, np.cumsum(e_c * s_c)])
    lows = np.arange(e[0], e[-1] - width + 1e-15, width / 20.0)
    i0 = np.searchsorted(e, lows, side="left")
    i1 = np.searchsorted(e, lows + width, side="left")
    n = (i1 - i0).astype(float)
    ok = n >= min_points
    if not np.any(ok):
        raise AnalysisError(f"no strain window of width {width:g} holds {min_points} samples")
    sx, sy = c1[i1] - c1[i0], c2[i1] - c2[i0]
    sxx, sxy = c11[i1] - c11[i0], c12[i1] - c12[i0]
    with np.errstate(divide="ignore", invalid="ignore"):
        den = n * sxx - sx * sx
        slope = np.where(ok & (den > 0), (n * sxy - sx * sy) / den, -np.inf)
    k = int(np.argmax(slope))
    sel = slice(int(i0[k]), int(i1[k]))
    ew, sw = e[sel], s[sel]
    if not np.ptp(ew) > 0:
        raise AnalysisError("the steepest strain window holds a single strain")
    e_mod, b = np.polyfit(ew, sw, 1)
    resid = sw - (e_mod * ew + b)
    ss_tot = float(np.sum((sw - sw.mean()) ** 2))
    r2 = 1.0 - float(resid @ resid) / ss_tot if ss_tot > 0 else float("nan")
    return ModulusFit(modulus_pa=float(e_mod), intercept_pa=float(b), r2=r2, strain_from=float(lows[k]),
                      strain_to=float(lows[k] + width), n_points=int(ew.size))


def _moving_mean(y: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Centred moving mean over n samples (shorter at the ends)."""
    if n <= 1 or y.size < n:
        return y
    kernel = np.ones(n)
    return np.convolve(y, kernel, mode="same") / np.convolve(np.ones_like(y), kernel, mode="same")


def offset_yield(strain: NDArray[np.float64], stress: NDArray[np.float64], fit: ModulusFit,
                 offset: float = YIELD_OFFSET, smooth_ticks: int = 25) -> tuple[float, float] | None:
    """(strain, stress) where the inelastic strain ε − (σ − b)/E first reaches `offset` beyond the fit window's start."""
    p = _moving_mean(strain - (stress - fit.intercept_pa) / fit.modulus_pa, smooth_ticks)
    after = np.nonzero(strain >= fit.strain_from)[0]
    if after.size == 0:
        return None
    i_start = int(after[0])
    over = np.nonzero(p[i_start:] >= offset)[0]
    if over.size == 0:
        return None
    i = i_start + int(over[0])
    if i == 0 or p[i] == p[i - 1]:
        return float(strain[i]), float(stress[i])
    w = (offset - p[i - 1]) / (p[i] - p[i - 1])
    return (float(strain[i - 1] + w * (strain[i] - strain[i - 1])),
            float(stress[i - 1] + w * (stress[i] - stress[i - 1])))


def analyze_tensile(
    t_s: ArrayLike,
    f_n: ArrayLike,
    x_p_m: ArrayLike,
    program: Program | None,
    *,
    diameter_m: float,
    length_m: float,
    kc_n_per_m: float,
    rupture_seq: int | None = None,
    fit_width_fraction: float = 0.2,
    smooth_ticks: int = 25,
    strain: ArrayLike | None = None,
) -> TensileResult:
    """Stress–strain figures of a ramp run's record; `rupture_seq` is the tick at which the rupture detector fired.

    `strain` is the record's strain from its own reference (the run's start at rest, or the sample's slack); without
    it, strain is taken from zero at the record's first sample."""
    t, f, x = as_arrays(t_s, f_n, x_p_m)
    area = check_geometry(diameter_m, length_m, kc_n_per_m)
    if not 0 < fit_width_fraction < 1:
        raise AnalysisError("fit_width_fraction must lie in (0, 1)")
    warnings: list[str] = []
    strain = record_strain(f, x, kc_n_per_m, length_m) if strain is None else np.asarray(strain, dtype=np.float64)
    stress = f / area
    rupture = None
    if rupture_seq is not None:
        rupture = rupture_point(t, f, strain, rupture_seq)
        end = rupture.break_seq + 1
    else:
        end = t.size
        warnings.append("the fibril did not rupture: the ultimate stress is the largest reached (a lower bound), "
                        "and there is no break")
    t0 = loading_start_s(program) if program is not None else 0.0
    load = np.nonzero(t[:end] >= t0 - 1e-12)[0]
    if load.size < 20:
        raise AnalysisError("fewer than 20 ticks between the start of the ramp and the break")
    i_load = int(load[0])
    i_uts = i_load + int(np.argmax(stress[i_load:end]))
    uts = float(stress[i_uts])
    e_curve, s_curve = strain[i_load:i_uts + 1], stress[i_load:i_uts + 1]
    span = float(np.max(e_curve) - np.min(e_curve)) if e_curve.size else 0.0
    if not span > MIN_STRAIN_SPAN:
        raise AnalysisError(f"the strain grows by less than {MIN_STRAIN_SPAN:g} over the ramp")
    width = fit_width_fraction * span
    fit = steepest_window(e_curve, s_curve, width)
    if not fit.modulus_pa > 0:
        raise AnalysisError("no window of the loading curve has a rising stress")
    yld = offset_yield(strain[i_load:end], stress[i_load:end], fit, YIELD_OFFSET, smooth_ticks)
    if yld is None:
        warnings.append(f"the curve does not depart by {YIELD_OFFSET:g} strain from the modulus line before "
                        f"{'the break' if rupture else 'its end'}: no yield point")
    strain_break = stress_break = tough = None
    if rupture is not None:
        j = rupture.break_seq
        strain_break, stress_break = rupture.strain, float(stress[j])  # the rupture point's strain, one figure
        tough = float(np.trapezoid(stress[:j + 1], strain[:j + 1]))
    return TensileResult(
        analysis_version=ANALYSIS_VERSION, diameter_m=diameter_m, length_m=length_m, area_m2=area,
        kc_n_per_m=kc_n_per_m, ruptured=rupture is not None, loading_from_s=float(t[i_load]),
        fit_width_strain=width, modulus_pa=fit.modulus_pa, modulus_intercept_pa=fit.intercept_pa,
        modulus_r2=fit.r2, modulus_fit_strain=(fit.strain_from, fit.strain_to), modulus_fit_points=fit.n_points,
        toe_strain=-fit.intercept_pa / fit.modulus_pa, yield_offset_strain=YIELD_OFFSET,
        yield_strain=None if yld is None else yld[0], yield_stress_pa=None if yld is None else yld[1],
        ultimate_stress_pa=uts, ultimate_strain=float(strain[i_uts]),
        strain_at_break=strain_break, stress_at_break_pa=stress_break, toughness_j_per_m3=tough,
        rupture=rupture, n_points=end, warnings=tuple(warnings),
    )
