"""Per-cycle analysis of triangular cycles (strain or force controlled): hysteresis, loss, set, peaks.

Definitions (docs/analysis.md, Cyclic loading):

- zero reference: the baseline (strain mode) or the preload hold (force mode): mean force F_ref and
  elongation X_ref over its last half (at most 1 s), up to 20 ms before its end; strain
  ε = (X − X_ref)/L0 with X = x_p − F/K_c; stress σ = (F − F_ref)/A in strain mode (from the start's
  force), σ = F/A in force mode (the preload included);
- a cycle is its program's "load i" and "unload i" ramps, from the start of the load to the end of the
  unload (the strain controller runs ramps on time, their corners shaped symmetrically about it);
- loop area W_d = ∮ σ dε over the cycle (trapezoids on the ticks): the energy dissipated per volume
  [J/m³], positive for a loop run clockwise (loading above unloading); loading work W_l = ∫ σ dε over
  the load ramp; hysteresis W_d/W_l;
- loss coefficient η = W_d/(π σ_a ε_a) with σ_a, ε_a half the cycle's stress and strain ranges (for a
  sinusoidal cycle of a linear material this is sin δ);
- peak stress and strain: the largest over the cycle;
- set strain: strain mode, the strain at which the unloading branch reaches zero stress: a straight line
  ε(σ) through its ticks between 3 σ_F/A and 15 % of the peak stress, before the stress first falls to
  3 σ_F/A, extrapolated to σ = 0 (σ_F the force noise, std(diff F)/√2 over the reference window); None
  if the stress stays above 3 σ_F/A; force mode, the strain at the end of the unload (mean over its last 5 %, at
  the lower force) less the strain at the start of the first load (the residual strain at the lower force);
- first vs steady state: the last cycle is the steady one; the first cycle's loop area and peak stress
  against it, and the first cycle whose loop area is within 5 % of the last one's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller import Hold, Program

from ._common import ANALYSIS_VERSION, AnalysisError, as_arrays, check_geometry, elongation_m, to_jsonable

LEAD_S = 0.02
"""A strain-controlled step or ramp is centred on its time: its motion begins up to this long before it."""
STEADY_BAND = 0.05
"""A cycle whose loop area is within this fraction of the last cycle's counts as steady."""


@dataclass(frozen=True)
class CycleResult:
    """One cycle (SI: Pa, J/m³, strain as a fraction)."""

    index: int
    start_s: float
    end_s: float
    loop_area_j_per_m3: float
    loading_work_j_per_m3: float
    hysteresis: float | None
    loss_coefficient: float | None
    peak_stress_pa: float
    peak_strain: float
    min_stress_pa: float
    min_strain: float
    set_strain: float | None


@dataclass(frozen=True)
class CyclicResult:
    """Cycles of a cyclic run and the first against the steady (last) one."""

    mode: str
    diameter_m: float
    area_m2: float
    length_m: float
    reference_force_n: float
    force_noise_n: float
    cycles: list[CycleResult]
    first_to_steady_loop_area: float | None
    first_to_steady_peak_stress: float | None
    steady_from_cycle: int | None
    version: str = field(default=ANALYSIS_VERSION)

    def as_dict(self) -> dict[str, object]:
        out = to_jsonable(self)
        assert isinstance(out, dict)
        return out


def cycle_windows(program: Program) -> tuple[tuple[float, float], list[tuple[float, float, float]]]:
    """((reference hold start, end), [(load start, unload start, unload end), ...]) of a cyclic program."""
    segs, starts = program.segments, program.starts
    if not segs or not isinstance(segs[0], Hold):
        raise AnalysisError("a cyclic program starts with its baseline (or preload) hold")
    loads = {s.name: i for i, s in enumerate(segs)}
    out = []
    k = 1
    while f"load {k}" in loads and f"unload {k}" in loads:
        i, j = loads[f"load {k}"], loads[f"unload {k}"]
        out.append((starts[i], starts[j], starts[j + 1]))
        k += 1
    if not out:
        raise AnalysisError("the program has no load/unload cycle")
    return (starts[0], starts[1]), out


def _mean(t: NDArray[np.float64], y: NDArray[np.float64], a: float, b: float) -> float:
    sel = (t >= a) & (t < b)
    if not np.any(sel):
        raise AnalysisError(f"no samples between {a:g} s and {b:g} s")
    return float(np.mean(y[sel]))


def loop_integral(sigma: NDArray[np.float64], eps: NDArray[np.float64]) -> float:
    """∫ σ dε along the samples (trapezoids)."""
    if sigma.size < 2:
        return 0.0
    return float(np.sum(0.5 * (sigma[1:] + sigma[:-1]) * np.diff(eps)))


def _set_strain(sigma: NDArray[np.float64], eps: NDArray[np.float64], threshold: float, peak: float) -> float | None:
    """Strain at which the unloading branch reaches σ = 0: a straight line ε(σ) through its ticks between
    `threshold` (3σ of the noise) and 15 % of the peak, before it first falls to the threshold, extrapolated to
    σ = 0 (a threshold crossing alone would sit 3σ/(dσ/dε) early); None if it does not fall that far."""
    below = np.nonzero(sigma <= threshold)[0]
    if below.size == 0:
        return None
    i = int(below[0])
    sel = np.nonzero(sigma[:i] <= max(0.15 * peak, threshold))[0]
    if sel.size < 3:
        return float(eps[i])
    slope, intercept = np.polyfit(sigma[sel], eps[sel], 1)
    return float(intercept)


def analyze_cyclic(
    t_s: ArrayLike,
    f_n: ArrayLike,
    x_p_m: ArrayLike,
    program: Program,
    *,
    mode: str,
    diameter_m: float,
    length_m: float,
    kc_n_per_m: float,
) -> CyclicResult:
    """Every finished cycle of a cyclic run's record."""
    t, f, x = as_arrays(t_s, f_n, x_p_m)
    area = check_geometry(diameter_m, length_m, kc_n_per_m)
    if mode not in ("strain", "force"):
        raise AnalysisError(f"unknown cyclic mode {mode!r}")
    (ref_start, ref_end), windows = cycle_windows(program)
    ref_to = ref_end - min(LEAD_S, 0.25 * (ref_end - ref_start))
    ref_from = max(ref_start, ref_to - min(1.0, 0.5 * (ref_end - ref_start)))
    f_ref = _mean(t, f, ref_from, ref_to)
    x_el = elongation_m(f, x, kc_n_per_m)
    eps = (x_el - _mean(t, x_el, ref_from, ref_to)) / length_m
    sigma = (f - f_ref) / area if mode == "strain" else f / area
    sel_ref = (t >= ref_from) & (t < ref_to)
    noise = float(np.std(np.diff(f[sel_ref])) / math.sqrt(2.0)) if np.count_nonzero(sel_ref) > 2 else 0.0
    dt = float(np.median(np.diff(t)))
    eps_start = None
    cycles: list[CycleResult] = []
    for k, (load, unload, end) in enumerate(windows, 1):
        if t[-1] < end - 2 * dt:
            break  # a run stopped early: the cycles it finished
        cyc = (t >= load) & (t < end)
        ld = (t >= load) & (t < unload)
        ul = (t >= unload) & (t < end)
        s_c, e_c = sigma[cyc], eps[cyc]
        if s_c.size < 4:
            raise AnalysisError(f"cycle {k} has too few ticks")
        w_d = loop_integral(s_c, e_c)
        w_l = loop_integral(sigma[ld], eps[ld])
        s_a = 0.5 * float(np.max(s_c) - np.min(s_c))
        e_a = 0.5 * float(np.max(e_c) - np.min(e_c))
        if eps_start is None:
            eps_start = _mean(t, eps, load - max(5 * dt, 0.01), load + dt)
        if mode == "strain":
            set_strain = _set_strain(sigma[ul], eps[ul], 3.0 * noise / area, float(np.max(s_c)))
        else:
            span = end - unload
            set_strain = _mean(t, eps, end - max(0.05 * span, 2 * dt), end) - eps_start
        cycles.append(CycleResult(
            index=k, start_s=float(load), end_s=float(end), loop_area_j_per_m3=w_d, loading_work_j_per_m3=w_l,
            hysteresis=w_d / w_l if w_l > 0 else None,
            loss_coefficient=w_d / (math.pi * s_a * e_a) if s_a > 0 and e_a > 0 else None,
            peak_stress_pa=float(np.max(s_c)), peak_strain=float(np.max(e_c)),
            min_stress_pa=float(np.min(s_c)), min_strain=float(np.min(e_c)), set_strain=set_strain))
    if not cycles:
        raise AnalysisError("the record ends before the first cycle does")
    last = cycles[-1]
    steady = next((c.index for c in cycles if last.loop_area_j_per_m3 > 0
                   and abs(c.loop_area_j_per_m3 / last.loop_area_j_per_m3 - 1) <= STEADY_BAND), None)
    return CyclicResult(
        mode=mode, diameter_m=diameter_m, area_m2=area, length_m=length_m, reference_force_n=f_ref, force_noise_n=noise, cycles=cycles,
        first_to_steady_loop_area=(cycles[0].loop_area_j_per_m3 / last.loop_area_j_per_m3
                                   if len(cycles) > 1 and last.loop_area_j_per_m3 != 0 else None),
        first_to_steady_peak_stress=(cycles[0].peak_stress_pa / last.peak_stress_pa
                                     if len(cycles) > 1 and last.peak_stress_pa != 0 else None),
        steady_from_cycle=steady if len(cycles) > 1 else None)
