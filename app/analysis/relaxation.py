"""Stress-relaxation analysis of a strain-controlled run: relaxation modulus E(t), a Prony (Maxwell–Wiechert) fit.

Definitions (docs/analysis.md, Stress relaxation):

- zero reference: mean force F_ref and elongation X_ref over the last half (at most 1 s) of the
  baseline, up to 20 ms before its end (the strain controller centres a step on its time, so the rise
  begins a few ms early); strain ε(t) = (X(t) − X_ref)/L0 with X = x_p − F/K_c, stress σ(t) = (F(t) − F_ref)/A;
- each level i: its held strain ε_i is the mean measured strain over its hold (from 50 ms in), its
  time origin t0_i the centroid of the strain's rise to it: the time of the ideal step of the same
  size with the same area under the strain from 20 ms before the segment's start to 50 ms into the hold (for a
  ramp at a rate, close to its midpoint; Zapas–Phillips, as the creep analysis does);
- E_i(t) = (σ(t) − σ_{i−1})/(ε_i − ε_{i−1}), t from t0_i: for the first level (from the zero) this is
  the relaxation modulus E(t) = σ(t)/ε0; for a later level of a ladder it is the incremental one,
  σ_{i−1} the stress at the end of the previous hold (earlier levels' own relaxation, still going on,
  is not separated out);
- E at 0.1, 1, 10, 100, 1000 s (those inside the fitted part of the hold), each from a straight-line
  fit over ±5 % of the time;
- Prony fit E(t) = E_∞ + Σ_k E_k e^{−t/λ_k}, k = 1..N, on E(t) resampled to `points_per_decade`
  log-spaced bins from `fit_from_s` (0.05 s, five times the step's rise) to the hold's end (bin means): for a given set of λ the fit is
  linear and non-negative (NNLS), and the λ are found by minimising the residual over log λ (Nelder–Mead
  from times spread evenly in log over the record). Selection rule for N: every N from 1 to
  min(`max_terms`, decades spanned + 1) is fitted, a fit counts only if each E_k carries at least 1 % of
  E_∞ + Σ E_k and its λ lie
  inside [t_first/2, 2 t_last] and apart by more than a factor 1.5, and the valid N with the lowest
  BIC = m ln(RSS/m) + (2N + 1) ln m (m bins) is kept. Residuals (bin times, residuals in Pa) come with
  the fit;
- relaxed fraction of a level: 1 − σ_end/σ_peak (σ_peak the largest 5 ms mean after the rise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize, nnls

from controller import Hold, Program, Ramp

from ._common import ANALYSIS_VERSION, AnalysisError, as_arrays, check_geometry, elongation_m, local_value, to_jsonable
from .creep import DECADE_TIMES_S, log_resample

RISE_SETTLE_S = 0.05
"""From this far into a hold on, the strain counts as held (the step's shaping reaches it in ~20 ms)."""
MIN_TERM_FRACTION = 0.01
"""A Prony term carrying less than this fraction of the fitted instantaneous modulus E_∞ + Σ E_k is not resolved."""
RISE_LEAD_S = 0.02
"""The strain controller centres a step on its time, so its rise begins up to this long before it."""


@dataclass(frozen=True)
class RelaxationLevel:
    """Times [s] of one level of a relaxation program: the start of its rise (step or ramp) and its hold."""

    rise_start_s: float
    hold_start_s: float
    hold_end_s: float
    strain: float
    """the commanded level (fraction)."""


def relaxation_levels(program: Program) -> tuple[float, float, list[RelaxationLevel]]:
    """(baseline start, baseline end, levels) of a relaxation program; AnalysisError for any other."""
    segs, starts = program.segments, program.starts
    if not segs or not isinstance(segs[0], Hold) or segs[0].name != "baseline":
        raise AnalysisError("a relaxation program starts with its baseline hold")
    levels: list[RelaxationLevel] = []
    i = 1
    while i < len(segs):
        rise = starts[i]
        if isinstance(segs[i], Ramp):
            i += 1
        seg = segs[i] if i < len(segs) else None
        if not isinstance(seg, Hold):
            raise AnalysisError("each level of a relaxation program is a hold (after an optional ramp)")
        levels.append(RelaxationLevel(rise, starts[i], starts[i + 1], seg.force_n))
        i += 1
    if not levels:
        raise AnalysisError("the relaxation program has no level")
    return starts[0], starts[1], levels


@dataclass(frozen=True)
class PronyRelaxationFit:
    """E(t) = E_∞ + Σ_k E_k e^{−t/λ_k} [Pa, s], with its residuals on the fitted bins."""

    n_terms: int
    e_inf_pa: float
    times_s: tuple[float, ...]
    moduli_pa: tuple[float, ...]
    rms_pa: float
    r2: float
    bic: float
    fitted_n_terms: tuple[int, ...]
    """the N that gave valid fits (the selection rule chose among them)."""
    residual_t_s: tuple[float, ...] = ()
    residual_pa: tuple[float, ...] = ()

    def modulus(self, t_s: ArrayLike) -> NDArray[np.float64]:
        t = np.asarray(t_s, dtype=float)
        e = np.full_like(t, self.e_inf_pa)
        for lam, ek in zip(self.times_s, self.moduli_pa):
            e = e + ek * np.exp(-t / lam)
        return e


@dataclass(frozen=True)
class LevelResult:
    """One level of a relaxation run (SI)."""

    index: int
    strain_commanded: float
    strain_held: float
    strain_held_std: float
    """standard deviation of the measured strain over the hold (the controller's hold plus the sensors' noise)."""
    strain_step: float
    time_origin_s: float
    hold_s: float
    stress_peak_pa: float
    stress_end_pa: float
    relaxed_fraction: float
    modulus_at: dict[str, float | None]
    """E_i at the decade times (s as keys), from a local line fit; None outside the hold."""
    prony: PronyRelaxationFit | None
    prony_error: str | None = None


@dataclass(frozen=True)
class RelaxationResult:
    """Stress relaxation of a strain-controlled run (SI)."""

    diameter_m: float
    area_m2: float
    length_m: float
    reference_force_n: float
    levels: list[LevelResult]
    fit_from_s: float
    version: str = field(default=ANALYSIS_VERSION)

    @property
    def first(self) -> LevelResult:
        return self.levels[0]

    def as_dict(self) -> dict[str, object]:
        out = to_jsonable(self)
        assert isinstance(out, dict)
        return out


def _prony_design(t: NDArray[np.float64], lams: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.column_stack([np.ones_like(t)] + [np.exp(-t / lam) for lam in lams])


def _nnls_fit(t: NDArray[np.float64], y: NDArray[np.float64], lams: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    a = _prony_design(t, lams)
    scale = float(np.max(np.abs(y))) or 1.0
    coef, _ = nnls(a, y / scale)
    coef = coef * scale
    r = y - a @ coef
    return coef, float(r @ r)


def fit_prony_relaxation(t: NDArray[np.float64], e: NDArray[np.float64], max_terms: int = 4) -> PronyRelaxationFit:
    """The Prony fit of E(t) on (t, e) bins, N chosen by the selection rule above; AnalysisError if none is valid."""
    if t.size < 6:
        raise AnalysisError("too few points for a Prony fit")
    t_first, t_last = float(t[0]), float(t[-1])
    decades = math.log10(t_last / t_first)
    n_max = max(1, min(max_terms, int(math.floor(decades)) + 1, (t.size - 1) // 2 - 1))
    m = t.size
    ss_tot = float(np.sum((e - e.mean()) ** 2))
    best: tuple[float, int, NDArray[np.float64], NDArray[np.float64], float] | None = None
    valid: list[int] = []
    for n in range(1, n_max + 1):
        # start: λ spread evenly in log over the record
        x0 = np.linspace(math.log(t_first), math.log(t_last), n + 2)[1:-1]

        def cost(logl: NDArray[np.float64]) -> float:
            return _nnls_fit(t, e, np.exp(logl))[1]

        res = minimize(cost, x0, method="Nelder-Mead",
                       options={"xatol": 1e-7, "fatol": 1e-12 * max(ss_tot, 1e-300), "maxiter": 4000 * n, "maxfev": 8000 * n})
        lams = np.exp(np.asarray(res.x, dtype=float))
        order = np.argsort(lams)
        lams = lams[order]
        coef, rss = _nnls_fit(t, e, lams)
        amps = coef[1:]
        ok = bool(np.all(amps > MIN_TERM_FRACTION * float(np.sum(coef)))
                  and lams[0] >= t_first / 2 and lams[-1] <= 2 * t_last
                  and np.all(lams[1:] / lams[:-1] > 1.5))
        if not ok:
            continue
        valid.append(n)
        bic = m * math.log(max(rss, 1e-300) / m) + (2 * n + 1) * math.log(m)
        if best is None or bic < best[0]:
            best = (bic, n, lams, coef, rss)
    if best is None:
        raise AnalysisError("no Prony fit with positive moduli and distinct times inside the record")
    bic, n, lams, coef, rss = best
    resid = e - _prony_design(t, lams) @ coef
    return PronyRelaxationFit(
        n_terms=n, e_inf_pa=float(coef[0]), times_s=tuple(float(v) for v in lams),
        moduli_pa=tuple(float(v) for v in coef[1:]), rms_pa=math.sqrt(rss / m),
        r2=1.0 - rss / ss_tot if ss_tot > 0 else 1.0, bic=bic, fitted_n_terms=tuple(valid),
        residual_t_s=tuple(float(v) for v in t), residual_pa=tuple(float(v) for v in resid))


def _mean(t: NDArray[np.float64], y: NDArray[np.float64], a: float, b: float) -> float:
    sel = (t >= a) & (t < b)
    if not np.any(sel):
        raise AnalysisError(f"no samples between {a:g} s and {b:g} s")
    return float(np.mean(y[sel]))


def analyze_relaxation(
    t_s: ArrayLike,
    f_n: ArrayLike,
    x_p_m: ArrayLike,
    program: Program,
    *,
    diameter_m: float,
    length_m: float,
    kc_n_per_m: float,
    fit_from_s: float = 0.05,
    points_per_decade: int = 20,
    max_terms: int = 4,
) -> RelaxationResult:
    """Relaxation modulus and Prony fit of every level of a relaxation run's record."""
    t, f, x = as_arrays(t_s, f_n, x_p_m)
    area = check_geometry(diameter_m, length_m, kc_n_per_m)
    base_start, base_end, levels = relaxation_levels(program)
    ref_to = base_end - min(RISE_LEAD_S, 0.25 * (base_end - base_start))
    ref_from = max(base_start, ref_to - min(1.0, 0.5 * (base_end - base_start)))
    f_ref = _mean(t, f, ref_from, ref_to)
    x_el = elongation_m(f, x, kc_n_per_m)
    x_ref = _mean(t, x_el, ref_from, ref_to)
    eps = (x_el - x_ref) / length_m
    sigma = (f - f_ref) / area
    dt = float(np.median(np.diff(t)))
    out: list[LevelResult] = []
    eps_prev, sig_prev = 0.0, 0.0
    for i, lv in enumerate(levels):
        if t[-1] < lv.hold_end_s - 2 * dt:
            if not out:
                raise AnalysisError("the record ends before the first relaxation hold does")
            break  # a run stopped early: the levels it finished
        held_from = lv.hold_start_s + RISE_SETTLE_S
        if held_from >= lv.hold_end_s:
            raise AnalysisError(f"hold {i + 1} is shorter than {RISE_SETTLE_S:g} s")
        sel_hold = (t >= held_from) & (t < lv.hold_end_s)
        eps_i = float(np.mean(eps[sel_hold]))
        eps_std = float(np.std(eps[sel_hold]))
        d_eps = eps_i - eps_prev
        if not abs(d_eps) > 0:
            raise AnalysisError(f"level {i + 1}: the strain did not change")
        rise = (t >= lv.rise_start_s - RISE_LEAD_S) & (t < held_from)
        area_rise = float(np.sum(eps[rise] - eps_prev) * dt)
        t0 = held_from - area_rise / d_eps
        sel = (t >= lv.rise_start_s - RISE_LEAD_S) & (t < lv.hold_end_s)
        tau = t[sel] - t0
        e_t = (sigma[sel] - sig_prev) / d_eps
        hold_len = lv.hold_end_s - t0
        at: dict[str, float | None] = {}
        for tt in DECADE_TIMES_S:
            ok = fit_from_s <= tt and tt * 1.05 <= float(tau[-1])
            at[f"{tt:g}"] = local_value(tau, e_t, tt, 0.05 * tt) if ok else None
        n5 = max(1, int(round(0.005 / dt)))
        post = (tau >= 0) & (t[sel] >= lv.hold_start_s)
        sig_level = sigma[sel][post]
        smooth = np.convolve(sig_level, np.ones(n5) / n5, mode="valid") if sig_level.size >= n5 else sig_level
        peak = float(np.max(smooth)) if smooth.size else math.nan
        end = _mean(t, sigma, lv.hold_end_s - min(0.5, 0.1 * (lv.hold_end_s - lv.hold_start_s)), lv.hold_end_s)
        prony: PronyRelaxationFit | None = None
        err: str | None = None
        fit_sel = tau >= fit_from_s
        if np.count_nonzero(fit_sel) > 10 and float(tau[-1]) > 3 * fit_from_s:
            tb, eb = log_resample(tau[fit_sel], e_t[fit_sel], fit_from_s, float(tau[-1]) + dt, points_per_decade)
            try:
                prony = fit_prony_relaxation(tb, eb, max_terms)
            except AnalysisError as exc:
                err = str(exc)
        else:
            err = "the hold is too short for a fit"
        out.append(LevelResult(
            index=i + 1, strain_commanded=lv.strain, strain_held=eps_i, strain_held_std=eps_std, strain_step=d_eps,
            time_origin_s=t0, hold_s=hold_len, stress_peak_pa=peak, stress_end_pa=end,
            relaxed_fraction=1.0 - (end - sig_prev) / (peak - sig_prev) if peak != sig_prev else math.nan,
            modulus_at=at, prony=prony, prony_error=err))
        eps_prev, sig_prev = eps_i, end
    return RelaxationResult(diameter_m=diameter_m, area_m2=area, length_m=length_m, reference_force_n=f_ref, levels=out, fit_from_s=fit_from_s)
