"""Creep analysis of a force-hold run: creep compliance J(t), model fits, creep rate, recovery.

Definitions (docs/analysis.md, Creep):

- zero reference: mean force F_ref and elongation X_ref over the last half (at most 1 s) of the
  preload; strain ε(t) = (X(t) − X_ref)/L0 with X = x_p − F/K_c;
- stress σ0 = (mean measured force over the hold − F_ref)/A, A = πd²/4 (the measured force, not
  the setpoint); with a zero preload this is ASTM D2990's creep compliance, otherwise the
  incremental one;
- time t from the midpoint of the loading ramp (Zapas–Phillips), J(t) = ε(t)/σ0;
- after a preload σ_p = F_ref/A > 0 the strain still holds the preload's own continuing response
  (Boltzmann superposition: ε = σ_p J(s) + σ0 J(t) + const, s the time since the preload was
  applied at the program's start, s = t + T). It is subtracted: the increment's
  J(t) = ε(t)/σ0 − (σ_p/σ0)·[J(t + T) − J̄_ref], with J(t + T) − J̄_ref = [J(t + T) − J(T)] +
  P(T): the first part from the increment's own J (its Prony fit past the end of the hold), the
  second P(T) = (ε/σ_p extrapolated to the load midpoint) from a straight-line fit of the
  preload segment's reference window; solved by fixed-point iteration (`PRELOAD_ITERATIONS`,
  each contracting by σ_p/σ0);
- J at log-spaced times 0.1, 1, 10, 100, 1000 s (those inside the fitted part of the hold),
  each from a straight-line fit over ±5 % of the time;
- fits on J(t) resampled to `points_per_decade` log-spaced bins (bin means), so that the long
  tail does not dominate:
    SLS      J = J0 + J1 (1 − e^{−t/τ})                   (E1 = 1/J0, E2 = 1/J1, η2 = E2 τ)
    Burgers  J = J0 + t/η1 + J2 (1 − e^{−t/τ2})           (E1 = 1/J0, E2 = 1/J2, η2 = E2 τ2)
    Prony    J = J0 + Σ J_i (1 − e^{−t/τ_i}) + t/η,  τ_i one per decade, all J ≥ 0 (NNLS)
  SLS and Burgers are separable: for a fixed τ they are linear and non-negative, so τ is found by
  a 1-D search in log τ with NNLS inside (no starting guess);
- creep rate: slope dε/dt of a straight line over the last `rate_fraction` of the hold [1/s];
- recovery (when the program unloads to a preload above zero and holds): recovered strain = ε
  at hold end − ε at recovery end; the residual ε at recovery end is the permanent strain within
  that recovery time (an upper bound on the plastic strain: slow units may still be recovering).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize_scalar, nnls

from controller import Hold, Program, Ramp

from ._common import ANALYSIS_VERSION, AnalysisError, as_arrays, check_geometry, elongation_m, local_value, to_jsonable

DECADE_TIMES_S = (0.1, 1.0, 10.0, 100.0, 1000.0)
PRELOAD_ITERATIONS = 6
"""Fixed-point iterations of the preload subtraction (the error shrinks by σ_p/σ0 each)."""


@dataclass(frozen=True)
class CreepTiming:
    """Times [s] of a creep program's phases (release and recovery None when it does not unload)."""

    preload_start_s: float
    load_start_s: float
    load_end_s: float
    hold_end_s: float
    preload_n: float
    hold_n: float
    release_end_s: float | None = None
    recovery_end_s: float | None = None

    @property
    def time_origin_s(self) -> float:
        """Midpoint of the loading ramp, t = 0 of J(t)."""
        return 0.5 * (self.load_start_s + self.load_end_s)

    @property
    def release_start_s(self) -> float:
        return self.hold_end_s

    @classmethod
    def from_program(cls, program: Program) -> CreepTiming:
        """Find preload, load, hold and optional release + recovery in a program (e.g. `controller.creep`)."""
        segs, starts = program.segments, program.starts
        preload_n = segs[0].at(0.0)

        def hold_at(i: int, force: float | None) -> bool:
            """Whether segment i is a hold (at `force`, or at any force but the preload when None)."""
            if i >= len(segs):
                return False
            seg = segs[i]
            if not isinstance(seg, Hold):
                return False
            return seg.force_n != preload_n if force is None else seg.force_n == force

        hold_i = next((i for i in range(1, len(segs)) if hold_at(i, None)), None)
        if hold_i is None:
            raise AnalysisError("the program has no hold at a force other than the preload")
        load_i = hold_i - 1 if isinstance(segs[hold_i - 1], Ramp) else hold_i
        hold_n = segs[hold_i].end_value()
        # Unloading: a ramp back to the preload (or an instant drop), then a hold at the preload.
        j = hold_i + 1
        rec_i = j + 1 if j < len(segs) and isinstance(segs[j], Ramp) and segs[j].end_value() == preload_n else j
        release_end = recovery_end = None
        if hold_at(rec_i, preload_n):
            release_end, recovery_end = starts[rec_i], starts[rec_i + 1]
        return cls(
            preload_start_s=starts[0], load_start_s=starts[load_i], load_end_s=starts[hold_i],
            hold_end_s=starts[hold_i + 1], preload_n=preload_n, hold_n=hold_n,
            release_end_s=release_end, recovery_end_s=recovery_end,
        )


@dataclass(frozen=True)
class CreepFit:
    """One model fitted to J(t): parameters (SI; None = infinite), goodness of fit on the resampled data."""

    model: str
    parameters: dict[str, float | None]
    r2: float
    rmse_per_pa: float
    n_points: int


@dataclass(frozen=True)
class PronyFit(CreepFit):
    """Prony series: J0, the unit compliances J_i at fixed τ_i, and the flow viscosity η."""

    tau_s: tuple[float, ...] = ()
    compliance_per_pa: tuple[float, ...] = ()
    j0_per_pa: float = 0.0
    flow_viscosity_pa_s: float | None = None

    def compliance(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """J(t) of the fitted series [1/Pa]."""
        return prony_compliance(t_s, self.j0_per_pa, self.compliance_per_pa, self.tau_s, self.flow_viscosity_pa_s)


@dataclass(frozen=True)
class Recovery:
    """Strain after unloading to the preload (relative to the zero reference).

    Each figure once: the strain at the hold's end is `CreepResult.strain_at_hold_end`; the strain at the
    recovery's end is `permanent_strain` (analysis versions before 4 also stored both here, as
    `strain_at_hold_end` and `strain_at_recovery_end`).
    """

    recovered_strain: float
    """strain at the hold's end − strain at the recovery's end"""
    permanent_strain: float
    """the strain at the recovery's end (above the preload reference)"""
    recovered_fraction: float | None
    recovery_s: float


@dataclass(frozen=True)
class PreloadResponse:
    """What the preload's own continuing creep added to ε(t)/σ0, subtracted to give the increment's J(t)."""

    preload_stress_pa: float
    """σ_p = F_ref/A, the preload taken as applied at the program's start"""
    stress_ratio: float
    """σ_p/σ0"""
    preload_age_s: float
    """T: time from the program's start to the load midpoint [s]"""
    reference_drift_per_pa: float
    """P(T): ε/σ_p of the preload's reference-window line at the load midpoint [1/Pa]"""
    subtracted_at: dict[str, float]
    """(σ_p/σ0)·[J(t + T) − J̄_ref] [1/Pa] at the decade times of `compliance_at`"""


@dataclass(frozen=True)
class CreepResult:
    """Creep of one run (SI units)."""

    analysis_version: str
    diameter_m: float
    length_m: float
    area_m2: float
    kc_n_per_m: float
    time_origin_s: float
    hold_s: float
    reference_force_n: float
    hold_force_mean_n: float
    hold_force_std_n: float
    stress_pa: float
    fit_from_s: float
    compliance_at: dict[str, float]
    """J [1/Pa] keyed by the time [s] as text ("0.1", "1", …)."""
    instantaneous_compliance_per_pa: float
    creep_rate_per_s: float
    creep_rate_window_s: tuple[float, float]
    strain_at_hold_end: float
    sls: CreepFit | None
    burgers: CreepFit | None
    prony: PronyFit | None
    recovery: Recovery | None
    resampled_t_s: tuple[float, ...]
    resampled_compliance_per_pa: tuple[float, ...]
    warnings: tuple[str, ...] = field(default=())
    preload: PreloadResponse | None = None
    """The preload's continuing response subtracted from J(t) (None: no preload, nothing subtracted)."""

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = to_jsonable(self)
        return out


# -- model functions (also for drawing the fits) -----------------------------------------------

def sls_compliance(t_s: ArrayLike, j0: float, j1: float, tau_s: float) -> NDArray[np.float64]:
    """Standard linear solid J(t) = J0 + J1 (1 − e^{−t/τ}) [1/Pa]."""
    t = np.asarray(t_s, float)
    return j0 - j1 * np.expm1(-t / tau_s)


def burgers_compliance(t_s: ArrayLike, j0: float, flow_per_pa_s: float, j2: float, tau_s: float) -> NDArray[np.float64]:
    """Burgers J(t) = J0 + t/η1 + J2 (1 − e^{−t/τ2}), with flow_per_pa_s = 1/η1 [1/(Pa·s)]."""
    t = np.asarray(t_s, float)
    return j0 + flow_per_pa_s * t - j2 * np.expm1(-t / tau_s)


def prony_compliance(
    t_s: ArrayLike, j0: float, compliances: tuple[float, ...], taus: tuple[float, ...], flow_viscosity_pa_s: float | None
) -> NDArray[np.float64]:
    """Prony J(t) = J0 + Σ J_i (1 − e^{−t/τ_i}) + t/η [1/Pa]."""
    t = np.asarray(t_s, float)
    j = np.full_like(t, j0)
    for ji, tau in zip(compliances, taus):
        j = j - ji * np.expm1(-t / tau)
    if flow_viscosity_pa_s is not None:
        j = j + t / flow_viscosity_pa_s
    return j


# -- fitting -----------------------------------------------------------------------------------

def _nnls(cols: list[NDArray[np.float64]], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Non-negative least squares on unit-norm columns; (coefficients, residual sum of squares)."""
    a = np.column_stack(cols)
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0] = 1.0
    coef, _ = nnls(a / scale, y)
    coef = coef / scale
    r = y - a @ coef
    return coef, float(r @ r)


def _goodness(y: NDArray[np.float64], yhat: NDArray[np.float64]) -> tuple[float, float]:
    res = y - yhat
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(res @ res) / ss_tot if ss_tot > 0 else float("nan")
    return r2, float(np.sqrt(np.mean(res ** 2)))


def _inv(v: float) -> float | None:
    return 1.0 / v if v > 0 else None


def _search_tau(
    t: NDArray[np.float64], cost: Callable[[float], float]
) -> float:
    """τ minimising cost(τ) over log τ in [t_min/10, 10 t_max]: grid, then bounded refinement."""
    lo, hi = math.log(t[0] / 10.0), math.log(t[-1] * 10.0)
    grid = np.linspace(lo, hi, 121)
    costs = [cost(math.exp(g)) for g in grid]
    k = int(np.argmin(costs))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    if b <= a:
        return math.exp(grid[k])
    res = minimize_scalar(lambda g: cost(math.exp(g)), bounds=(a, b), method="bounded", options={"xatol": 1e-6})
    return math.exp(float(res.x)) if res.fun <= costs[k] else math.exp(grid[k])


def fit_sls(t: NDArray[np.float64], j: NDArray[np.float64]) -> CreepFit:
    """Standard linear solid fitted to J(t) (separable: NNLS inside a 1-D search in log τ)."""
    one = np.ones_like(t)
    tau = _search_tau(t, lambda tau: _nnls([one, -np.expm1(-t / tau)], j)[1])
    (j0, j1), _ = _nnls([one, -np.expm1(-t / tau)], j)
    r2, rmse = _goodness(j, sls_compliance(t, j0, j1, tau))
    e2 = _inv(j1)
    return CreepFit(
        model="sls",
        parameters={"e1_pa": _inv(j0), "e2_pa": e2, "tau_s": tau, "eta2_pa_s": None if e2 is None else e2 * tau},
        r2=r2, rmse_per_pa=rmse, n_points=int(t.size),
    )


def fit_burgers(t: NDArray[np.float64], j: NDArray[np.float64]) -> CreepFit:
    """Burgers model fitted to J(t) (separable: NNLS inside a 1-D search in log τ2)."""
    one = np.ones_like(t)
    tau = _search_tau(t, lambda tau: _nnls([one, t, -np.expm1(-t / tau)], j)[1])
    (j0, c, j2), _ = _nnls([one, t, -np.expm1(-t / tau)], j)
    r2, rmse = _goodness(j, burgers_compliance(t, j0, c, j2, tau))
    e2 = _inv(j2)
    return CreepFit(
        model="burgers",
        parameters={
            "e1_pa": _inv(j0), "eta1_pa_s": _inv(c), "e2_pa": e2, "tau2_s": tau,
            "eta2_pa_s": None if e2 is None else e2 * tau,
        },
        r2=r2, rmse_per_pa=rmse, n_points=int(t.size),
    )


def decade_taus(t_first_s: float, t_last_s: float) -> tuple[float, ...]:
    """One retardation time per decade, 10^k for the decades inside [t_first, t_last]."""
    k0 = math.ceil(math.log10(t_first_s) - 1e-9)
    k1 = math.floor(math.log10(t_last_s) + 1e-9)
    return tuple(10.0 ** k for k in range(k0, k1 + 1))


def fit_prony(t: NDArray[np.float64], j: NDArray[np.float64], taus: tuple[float, ...] | None = None) -> PronyFit:
    """Prony series with fixed τ_i (default one per decade) and a flow term, by NNLS."""
    taus = decade_taus(float(t[0]), float(t[-1])) if taus is None else tuple(taus)
    cols = [np.ones_like(t)] + [-np.expm1(-t / tau) for tau in taus] + [t]
    coef, _ = _nnls(cols, j)
    j0, units, flow = float(coef[0]), tuple(float(c) for c in coef[1:-1]), float(coef[-1])
    eta = _inv(flow)
    fit_j = prony_compliance(t, j0, units, taus, eta)
    r2, rmse = _goodness(j, fit_j)
    params: dict[str, float | None] = {"j0_per_pa": j0, "e0_pa": _inv(j0), "flow_viscosity_pa_s": eta}
    for tau, ji in zip(taus, units):
        params[f"j_{tau:g}s_per_pa"] = ji
    return PronyFit(
        model="prony", parameters=params, r2=r2, rmse_per_pa=rmse, n_points=int(t.size),
        tau_s=taus, compliance_per_pa=units, j0_per_pa=j0, flow_viscosity_pa_s=eta,
    )


def log_resample(
    t: NDArray[np.float64], y: NDArray[np.float64], t_from: float, t_to: float, points_per_decade: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Bin means of (t, y) over log-spaced bins between t_from and t_to (empty bins dropped)."""
    n = max(2, int(math.ceil(points_per_decade * math.log10(t_to / t_from))))
    edges = np.geomspace(t_from, t_to, n + 1)
    idx = np.searchsorted(edges, t, side="right") - 1
    keep = (idx >= 0) & (idx < n) & (t >= t_from) & (t <= t_to)
    idx, tk, yk = idx[keep], t[keep], y[keep]
    counts = np.bincount(idx, minlength=n)
    ok = counts > 0
    tm = np.bincount(idx, weights=tk, minlength=n)[ok] / counts[ok]
    ym = np.bincount(idx, weights=yk, minlength=n)[ok] / counts[ok]
    return tm, ym


# -- the analysis ------------------------------------------------------------------------------

def _settled_s(tau: NDArray[np.float64], f: NDArray[np.float64], f_mean: float, dt: float, band: float = 0.01) -> float:
    """Time after which the force (5 ms moving mean) stays within ±band of the hold mean."""
    n = max(1, int(round(0.005 / dt)))
    fs = np.convolve(f, np.ones(n) / n, mode="same") if f.size > n else f
    outside = np.nonzero(np.abs(fs[: f.size - n] - f_mean) > band * abs(f_mean))[0]
    return float(tau[outside[-1] + 1]) if outside.size else float(tau[0])


def _subtract_preload(
    tau: NDArray[np.float64], j_measured: NDArray[np.float64], ratio: float, age_s: float, drift_per_pa: float,
    start: float, end: float, points_per_decade: int, prony_tau_s: tuple[float, ...] | None, dt: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(the increment's J at `tau`, what was subtracted) from ε/σ0 = J(t) + ratio·([J(t + T) − J(T)] + P(T)).

    J(t + T) inside the hold is the increment's own J (a 5-tick moving mean); past the hold's end its
    Prony fit, joined to the data at the end.
    """
    n = max(1, int(round(0.005 / dt))) | 1
    j = j_measured.copy()
    subtracted = np.zeros_like(j)
    taus = decade_taus(start, end) if prony_tau_s is None else prony_tau_s
    for _ in range(PRELOAD_ITERATIONS):
        smooth = np.convolve(j, np.ones(n) / n, mode="same") if j.size > n else j
        t_log, j_log = log_resample(tau, j, start, end, points_per_decade)
        if t_log.size < 3:
            raise AnalysisError("the hold is too short to subtract the preload's response")
        fit = fit_prony(t_log, j_log, taus)
        j_end = local_value(tau, j, end, max(0.02 * end, 2 * dt))
        offset = (j_end if j_end is not None else float(smooth[-1])) - float(fit.compliance(np.array([end]))[0])

        def j_at(tt: NDArray[np.float64]) -> NDArray[np.float64]:
            inside = np.interp(tt, tau, smooth)
            past = fit.compliance(tt) + offset
            return np.where(tt <= end, inside, past)

        subtracted = ratio * (j_at(tau + age_s) - j_at(np.array([age_s]))[0] + drift_per_pa)
        j = j_measured - subtracted
    return j, subtracted


def _window_mean(t: NDArray[np.float64], y: NDArray[np.float64], a: float, b: float) -> float:
    sel = (t >= a) & (t < b)
    if not np.any(sel):
        raise AnalysisError(f"no samples between {a:g} s and {b:g} s")
    return float(np.mean(y[sel]))


def analyze_creep(
    t_s: ArrayLike,
    f_n: ArrayLike,
    x_p_m: ArrayLike,
    program: Program | CreepTiming,
    *,
    diameter_m: float,
    length_m: float,
    kc_n_per_m: float,
    fit_from_s: float | None = None,
    points_per_decade: int = 20,
    rate_fraction: float = 0.3,
    prony_tau_s: tuple[float, ...] | None = None,
    subtract_preload: bool = True,
) -> CreepResult:
    """Creep compliance, fits, creep rate and recovery from a creep run's record.

    `t_s` is time since the program started [s], `f_n` the measured force [N], `x_p_m` the
    measured piezo position [m]. `fit_from_s` (time after the load midpoint) defaults to the
    later of five loading times and the time the force settles within ±1 % of its hold mean
    (at most a tenth of the hold): earlier data show the ramp and the controller, not the fibril.
    After a preload above zero, J(t) is the force increment's, the preload's continuing response
    subtracted (`subtract_preload`, module docstring).
    """
    t, f, x = as_arrays(t_s, f_n, x_p_m)
    area = check_geometry(diameter_m, length_m, kc_n_per_m)
    timing = program if isinstance(program, CreepTiming) else CreepTiming.from_program(program)
    if not 0 < rate_fraction <= 1:
        raise AnalysisError("rate_fraction must lie in (0, 1]")
    dt = float(np.median(np.diff(t)))
    if t[-1] < timing.hold_end_s - 2 * dt:
        raise AnalysisError("the record ends before the hold does")
    warnings: list[str] = []
    x_el = elongation_m(f, x, kc_n_per_m)

    pre_len = timing.load_start_s - timing.preload_start_s
    if pre_len > 2 * dt:
        a = timing.load_start_s - min(0.5 * pre_len, 1.0)
        f_ref = _window_mean(t, f, a, timing.load_start_s)
        x_ref = _window_mean(t, x_el, a, timing.load_start_s)
    else:
        f_ref, x_ref = float(f[0]), float(x_el[0])
    strain = (x_el - x_ref) / length_m

    hold = (t >= timing.load_end_s) & (t < timing.hold_end_s)
    if np.count_nonzero(hold) < 10:
        raise AnalysisError("the hold has fewer than 10 samples")
    f_hold = float(np.mean(f[hold]))
    stress = (f_hold - f_ref) / area
    if not abs(stress) > 0:
        raise AnalysisError("the hold force equals the preload: no creep stress")
    t0 = timing.time_origin_s
    hold_s = timing.hold_end_s - t0
    tau = t[hold] - t0
    j = strain[hold] / stress

    ramp_s = timing.load_end_s - timing.load_start_s
    preload: PreloadResponse | None = None
    subtract = subtract_preload and pre_len > 2 * dt and timing.preload_n > 0 and f_ref > 0
    if fit_from_s is None:
        settled = _settled_s(tau, f[hold], f_hold, dt)
        start = max(5.0 * ramp_s, 10.0 * dt, float(tau[0]), min(settled, 0.1 * hold_s))
    else:
        start = max(fit_from_s, float(tau[0]))
    end = float(tau[-1])
    if not end > 1.5 * start:
        raise AnalysisError("the hold is too short for a creep analysis")
    if subtract:
        a_ref = timing.load_start_s - min(0.5 * pre_len, 1.0)
        ref = (t >= a_ref) & (t < timing.load_start_s)
        sigma_p = f_ref / area
        drift = 0.0
        if np.count_nonzero(ref) >= 2:
            slope, icpt = np.polyfit(t[ref] - t0, strain[ref], 1)
            drift = float(icpt) / sigma_p  # ε/σ_p of the preload's line at the load midpoint
        try:
            j, subtracted = _subtract_preload(tau, j, sigma_p / stress, t0 - timing.preload_start_s, drift, start, end,
                                              points_per_decade, prony_tau_s, dt)
        except AnalysisError as exc:
            warnings.append(f"{exc}: J(t) is ε/σ0, the preload's own creep included")
        else:
            preload = PreloadResponse(
                preload_stress_pa=sigma_p, stress_ratio=sigma_p / stress, preload_age_s=t0 - timing.preload_start_s,
                reference_drift_per_pa=drift, subtracted_at={})
    j_at: dict[str, float] = {}
    for tk in DECADE_TIMES_S:
        if start <= tk <= end * (1 - 0.05):
            v = local_value(tau, j, tk, max(0.05 * tk, 1.5 * dt))
            if v is not None:
                j_at[f"{tk:g}"] = v
    if preload is not None:
        at = {k: v for k, v in ((f"{tk:g}", local_value(tau, subtracted, tk, max(0.05 * tk, 1.5 * dt)))
                                for tk in DECADE_TIMES_S if f"{tk:g}" in j_at) if v is not None}
        preload = PreloadResponse(**{**preload.__dict__, "subtracted_at": at})
    t_log, j_log = log_resample(tau, j, start, end, points_per_decade)
    sls = burgers = prony = None
    if t_log.size >= 6:
        sls = fit_sls(t_log, j_log)
        burgers = fit_burgers(t_log, j_log)
        prony = fit_prony(t_log, j_log, decade_taus(start, end) if prony_tau_s is None else prony_tau_s)
    else:
        warnings.append("too few resampled points for the model fits")

    rate_from = timing.hold_end_s - rate_fraction * (timing.hold_end_s - timing.load_end_s)
    rate_sel = hold & (t >= rate_from)
    rate = float(np.polyfit(t[rate_sel] - rate_from, strain[rate_sel], 1)[0]) if np.count_nonzero(rate_sel) >= 2 else float("nan")
    end_half = max(0.02 * (timing.hold_end_s - timing.load_end_s), 2 * dt)
    eps_hold_end = local_value(t[hold], strain[hold], timing.hold_end_s, end_half)
    if eps_hold_end is None:
        eps_hold_end = float(strain[hold][-1])

    recovery = None
    if timing.recovery_end_s is not None and timing.release_end_s is not None:
        if timing.preload_n <= 0:
            # At zero force the fibril may hang slack: its length, hence the strain, is not measured.
            warnings.append("the recovery is at zero force, where the fibril may be slack; no recovery figures")
        elif t[-1] < timing.recovery_end_s - 2 * dt:
            warnings.append("the record ends before the recovery does; no recovery figures")
        elif not np.any((t >= timing.release_end_s) & (t < timing.recovery_end_s)):
            warnings.append("the recovery is shorter than a tick; no recovery figures")
        else:
            rec = (t >= timing.release_end_s) & (t < timing.recovery_end_s)
            rec_half = max(0.02 * (timing.recovery_end_s - timing.release_end_s), 2 * dt)
            eps_rec = local_value(t[rec], strain[rec], timing.recovery_end_s, rec_half)
            if eps_rec is None:
                eps_rec = float(strain[rec][-1])
            recovered = eps_hold_end - eps_rec
            recovery = Recovery(
                recovered_strain=recovered, permanent_strain=eps_rec, recovered_fraction=recovered / eps_hold_end if eps_hold_end else None,
                recovery_s=timing.recovery_end_s - 0.5 * (timing.hold_end_s + timing.release_end_s),
            )
    return CreepResult(
        analysis_version=ANALYSIS_VERSION, diameter_m=diameter_m, length_m=length_m, area_m2=area,
        kc_n_per_m=kc_n_per_m, time_origin_s=t0, hold_s=hold_s, reference_force_n=f_ref,
        hold_force_mean_n=f_hold, hold_force_std_n=float(np.std(f[hold])), stress_pa=stress, fit_from_s=start,
        compliance_at=j_at,
        instantaneous_compliance_per_pa=prony.j0_per_pa if prony is not None else float(j_log[0]),
        creep_rate_per_s=rate, creep_rate_window_s=(rate_from, timing.hold_end_s),
        strain_at_hold_end=eps_hold_end, sls=sls, burgers=burgers, prony=prony, recovery=recovery,
        resampled_t_s=tuple(float(v) for v in t_log), resampled_compliance_per_pa=tuple(float(v) for v in j_log),
        warnings=tuple(warnings), preload=preload,
    )
