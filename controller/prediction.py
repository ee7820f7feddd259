"""Predicted step response of a controller on a spring fibril, and admission of a run on what it predicts.

A real fibril is close to a spring, so the prediction closes the loop around the closed-loop
piezo (second order, ZOH-discretised exactly) and a spring of series stiffness k_s (cantilever
and fibril in series), and runs the controller object itself — the very law the loop runs — on
that linear plant for a step. Overshoot is the raw peak above the command in % of the step;
settling the last exit from 5 % of the step around the command. Stability comes from the
eigenvalues of the linearised loop (`controller.stability` for the paper's three,
`auto_loop_matrix` for `auto`). Creep, the toe and noise are not in the prediction; the benchmark
and the tests compare it with the realistic twin.

`admit` predicts over the stiffness range a sample may show (its geometry over an E range, the
calibrated K_c) and refuses where the overshoot would pass the limit or the loop is unstable.
For `auto` it checks both of its phases: the prior (the stiffest fibril of the range as nominal)
over the whole range, and the identified loop over the stiffness ratios its identification
leaves open (± 2 trust limits) for overshoot and over `stiffness_range` for stability.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from .laws import build_controller
from .params import AutoTuning, ControllerKind, ControllerSettings
from .robust import AutoController, piezo_wn, series_stiffness
from .stability import Compliance, LoopModel, force_plant, spectral_radius, spring_compliance

_SETTLE_BAND = 0.05


def _piezo_zoh(period_s: float, bandwidth_hz: float, damping: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    wn = piezo_wn(bandwidth_hz, damping)
    aug = np.zeros((3, 3))
    aug[:2, :2] = [[0.0, 1.0], [-wn * wn, -2.0 * damping * wn]]
    aug[1, 2] = wn * wn
    e = expm(aug * period_s)
    return e[:2, :2], e[:2, 2]


@dataclass(frozen=True)
class PredictedStep:
    """A step predicted on a spring of series stiffness k_s (true over nominal: gamma)."""

    series_stiffness_n_per_m: float
    gamma: float
    """true series stiffness over the one the controller assumes."""
    overshoot_pct: float | None
    settling_time_s: float | None
    spectral_radius: float
    stable: bool


Fibril = float | Compliance
"""A fibril for the prediction: a spring of stiffness K_f [N/m], or a dynamic compliance C(s) (e.g. Kelvin–Voigt)."""


def fibril_plant(fibril: Fibril, kc_true_n_per_m: float, period_s: float = 1e-3, *, piezo_bandwidth_hz: float = 150.0,
                 piezo_damping: float = 0.7) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(Φ, Γ, c_q, c_f) of piezo → cantilever + fibril, ZOH-exact; K_c = inf: the fibril alone (f = K_f q for a spring)."""
    if isinstance(fibril, (int, float)) and math.isinf(kc_true_n_per_m):
        phi, gam = _piezo_zoh(period_s, piezo_bandwidth_hz, piezo_damping)
        c_q = np.array([1.0, 0.0])
        return phi, gam, c_q, float(fibril) * c_q
    comp = spring_compliance(float(fibril)) if isinstance(fibril, (int, float)) else fibril
    return force_plant(comp, kc_true_n_per_m, period_s, piezo_bandwidth_hz, piezo_damping)


def linear_step(
    settings: ControllerSettings,
    fibril: Fibril,
    kc_true_n_per_m: float,
    period_s: float = 1e-3,
    *,
    piezo_bandwidth_hz: float = 150.0,
    piezo_damping: float = 0.7,
    n_ticks: int = 1000,
    identified: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(force, command) deviations [N] of a 1 µN step at tick 10 on the linear plant of `fibril` behind K_c.

    `identified=True` runs `auto` as after a trusted probe that found its nominal exactly.
    """
    phi, gam, c_q, c_f = fibril_plant(fibril, kc_true_n_per_m, period_s, piezo_bandwidth_hz=piezo_bandwidth_hz,
                                      piezo_damping=piezo_damping)
    st = settings
    if st.kind is ControllerKind.AUTO:
        st = st.model_copy(update={"auto": st.auto.model_copy(update={"probe": False})})
    span = 1.0  # travel far beyond any step here: anti-windup never acts
    ctrl = build_controller(st, period_s, -span, span)
    if identified and isinstance(ctrl, AutoController):
        ctrl.assume_identified(ctrl.k_prior)
    ctrl.reset(0.0, 0.0)
    step_n = 1e-6
    x = np.zeros(phi.shape[0])
    f_out = np.full(n_ticks, np.nan)
    r_out = np.full(n_ticks, step_n)
    for k in range(n_ticks):
        q = float(c_q @ x)
        f = float(c_f @ x)
        r = step_n if k >= 10 else 0.0
        u = ctrl.step(r, f, q)
        f_out[k] = f
        r_out[k] = r
        if not math.isfinite(u) or abs(u) > 1e3:
            break
        x = phi @ x + gam * u
    return f_out, r_out


def _figures(f: NDArray[np.float64], r: NDArray[np.float64], period_s: float) -> tuple[float | None, float | None]:
    step = float(r[-1] - r[0])
    post = np.nonzero(r != r[0])[0]
    if step == 0 or post.size == 0 or not np.all(np.isfinite(f)):
        return None, None
    i0 = int(post[0])
    over = max(0.0, float(np.max((f[i0:] - r[i0:]) * np.sign(step)))) / abs(step) * 100.0
    outside = np.nonzero(np.abs(f[i0:] - r[i0:]) > _SETTLE_BAND * abs(step))[0]
    if outside.size == 0:
        return over, 0.0
    last = int(outside[-1])
    if last >= f.size - i0 - 1:
        return over, None
    return over, (last + 1) * period_s


def auto_loop_matrix(tuning: AutoTuning, gamma: float, period_s: float = 1e-3, *,
                     piezo_bandwidth_hz: float = 150.0, piezo_damping: float = 0.7, identified: bool = True) -> NDArray[np.float64]:
    """Transition matrix of `auto`'s feedback loop on a spring γ times its nominal (normalised: k̂_s = 1).

    State [q, q̇, Q-filter output, PI integral]: the command shaping and feed-forward act on the
    command only, so they hold no loop poles. On the prior (`identified=False`) the PI has no
    integral, and the state no integral either.
    """
    plant = fibril_plant(gamma, math.inf, period_s, piezo_bandwidth_hz=piezo_bandwidth_hz, piezo_damping=piezo_damping)
    return auto_plant_matrix(tuning, 1.0, plant, period_s, identified=identified)


def auto_plant_matrix(
    tuning: AutoTuning,
    k_nominal_n_per_m: float,
    plant: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    period_s: float = 1e-3,
    *,
    identified: bool = True,
) -> NDArray[np.float64]:
    """Transition matrix of `auto`'s feedback loop with nominal k̂_s on any linear plant (Φ, Γ, c_q, c_f) (`fibril_plant`)."""
    phi, gam, c_q, c_f = plant
    n_p = phi.shape[0]
    n = n_p + (2 if identified else 1)
    i_c = n_p
    alpha = math.exp(-2 * math.pi * tuning.q_bandwidth_hz * period_s)
    inv_k = 1.0 / k_nominal_n_per_m
    q = np.zeros(n)
    q[:n_p] = c_q
    f = np.zeros(n)
    f[:n_p] = c_f
    own_c = np.zeros(n)
    own_c[i_c] = 1.0
    c = alpha * own_c + (1.0 - alpha) * (k_nominal_n_per_m * q - f)
    e = -f
    u = c * inv_k + tuning.kp * inv_k * e
    a = np.zeros((n, n))
    if identified:
        own_i = np.zeros(n)
        own_i[n_p + 1] = 1.0
        integ = own_i + tuning.ki_per_s * period_s * inv_k * e
        u = u + integ
        a[n_p + 1] = integ
    a[:n_p, :n_p] = phi
    a[:n_p] += np.outer(gam, u)
    a[i_c] = c
    return a


def _radius(settings: ControllerSettings, fibril: Fibril, kc_true: float, period_s: float,
            bw: float, zeta: float, identified: bool) -> float:
    if settings.kind is ControllerKind.AUTO:
        plant = fibril_plant(fibril, kc_true, period_s, piezo_bandwidth_hz=bw, piezo_damping=zeta)
        k_nom = series_stiffness(settings.nominal.kc_n_per_m, settings.nominal.kf_n_per_m)
        a = auto_plant_matrix(settings.auto, k_nom, plant, period_s, identified=identified)
        return float(np.max(np.abs(np.linalg.eigvals(a))))
    if isinstance(fibril, (int, float)) and math.isinf(kc_true):
        return math.inf  # the paper's laws need a cantilever in series
    return spectral_radius(settings, fibril, LoopModel(period_s=period_s, kc_n_per_m=kc_true,
                                                       piezo_bandwidth_hz=bw, piezo_damping=zeta))


def predict(settings: ControllerSettings, fibril: Fibril, kc_true_n_per_m: float, period_s: float = 1e-3, *,
            piezo_bandwidth_hz: float = 150.0, piezo_damping: float = 0.7, identified: bool = False) -> PredictedStep:
    """Overshoot, settling and spectral radius of a step with this controller on `fibril` (a K_f [N/m] or a C(s)) behind K_c."""
    radius = _radius(settings, fibril, kc_true_n_per_m, period_s, piezo_bandwidth_hz, piezo_damping, identified)
    stable = radius < 1.0
    over = settle = None
    if stable:
        f, r = linear_step(settings, fibril, kc_true_n_per_m, period_s, piezo_bandwidth_hz=piezo_bandwidth_hz,
                           piezo_damping=piezo_damping, identified=identified)
        over, settle = _figures(f, r, period_s)
    nominal = series_stiffness(settings.nominal.kc_n_per_m, settings.nominal.kf_n_per_m)
    ks = _static_series(fibril, kc_true_n_per_m)
    return PredictedStep(ks, ks / nominal, over, settle, radius, stable)


def _static_series(fibril: Fibril, kc: float) -> float:
    """Static series stiffness of cantilever and fibril [N/m] (the fibril's C(0) for a compliance)."""
    if isinstance(fibril, (int, float)):
        kf = float(fibril)
    else:
        num, den = np.asarray(fibril[0], float), np.asarray(fibril[1], float)
        kf = float(den[-1] / num[-1]) if num[-1] != 0 else math.inf
    return kf if math.isinf(kc) else series_stiffness(kc, kf)


def _poly(c: object) -> str:
    coeffs = [float(v) for v in c]  # type: ignore[attr-defined]
    n = len(coeffs) - 1
    return " + ".join(f"{v:.3g}" + (f" s^{n - i}" if n - i > 1 else " s" if n - i == 1 else "") for i, v in enumerate(coeffs))


@dataclass(frozen=True)
class Admission:
    """Whether a controller may run on a sample, with the predictions it rests on."""

    admitted: bool
    kind: str
    message: str
    overshoot_limit_pct: float
    worst_overshoot_pct: float | None
    predictions: list[PredictedStep] = field(default_factory=list)
    identified_predictions: list[PredictedStep] = field(default_factory=list)
    """`auto` only: its identified loop at the stiffness ratios the identification leaves open."""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def admit(
    settings: ControllerSettings,
    kf_min_n_per_m: float,
    kf_max_n_per_m: float,
    kc_true_n_per_m: float,
    period_s: float = 1e-3,
    *,
    overshoot_limit_pct: float | None = 10.0,
    piezo_bandwidth_hz: float = 150.0,
    piezo_damping: float = 0.7,
    points: int = 7,
    fibril: Compliance | None = None,
) -> Admission:
    """Predict the step over fibril stiffness kf_min…kf_max [N/m] with the calibrated K_c; admit or refuse.

    `overshoot_limit_pct=None` refuses only a predicted instability.
    `fibril`: a known dynamic compliance (the paper twin's Kelvin–Voigt fibril) to predict on
    instead of the spring range.
    """
    if not 0 < kf_min_n_per_m <= kf_max_n_per_m:
        raise ValueError("need 0 < kf_min <= kf_max")
    if overshoot_limit_pct is None:  # stability only
        overshoot_limit_pct = math.inf
    fibrils: list[Fibril] = ([fibril] if fibril is not None else
                             [float(k) for k in np.geomspace(kf_min_n_per_m, kf_max_n_per_m, points)])
    preds = [predict(settings, fb, kc_true_n_per_m, period_s, piezo_bandwidth_hz=piezo_bandwidth_hz,
                     piezo_damping=piezo_damping) for fb in fibrils]
    ident: list[PredictedStep] = []
    if settings.kind is ControllerKind.AUTO:
        tun = settings.auto
        k_nom = series_stiffness(settings.nominal.kc_n_per_m, settings.nominal.kf_n_per_m)
        lo, hi = tun.stiffness_range
        if fibril is not None:
            # On a known fibril the probe finds its static series stiffness: the identified loop runs on that.
            kf0 = 1.0 / (1.0 / _static_series(fibril, kc_true_n_per_m) - 1.0 / settings.nominal.kc_n_per_m)
            ident_settings = settings.model_copy(update={"nominal": settings.nominal.model_copy(update={"kf_n_per_m": kf0})})
            ident.append(predict(ident_settings, fibril, kc_true_n_per_m, period_s, identified=True,
                                 piezo_bandwidth_hz=piezo_bandwidth_hz, piezo_damping=piezo_damping))
        for g in sorted({1.0 - 2 * tun.trust_rel_uncertainty, 1.0, 1.0 + 2 * tun.trust_rel_uncertainty, lo, hi}):
            p = predict(settings, g * k_nom, math.inf, period_s, identified=True, piezo_bandwidth_hz=piezo_bandwidth_hz,
                        piezo_damping=piezo_damping)
            in_band = abs(g - 1.0) <= 2 * tun.trust_rel_uncertainty + 1e-12
            # Outside what the identification leaves open only stability counts, not the overshoot.
            ident.append(p if in_band else PredictedStep(p.series_stiffness_n_per_m, p.gamma, None, None,
                                                         p.spectral_radius, p.stable))
    checked = preds + ident
    unstable = [p for p in checked if not p.stable]
    overs = [p.overshoot_pct for p in checked if p.overshoot_pct is not None]
    worst = max(overs) if overs else None
    name = settings.kind.value
    span = (f"fibril stiffness {kf_min_n_per_m:.3g}–{kf_max_n_per_m:.3g} N/m on K_c {kc_true_n_per_m:.3g} N/m" if fibril is None
            else f"the twin's own fibril C(s) = {_poly(fibril[0])}/({_poly(fibril[1])}) on K_c {kc_true_n_per_m:.3g} N/m")
    other = "" if settings.kind is ControllerKind.AUTO else "; the robust controller auto holds this range"
    if unstable:
        bad = unstable[0]
        msg = (f"{name} would be unstable for a series stiffness of {bad.series_stiffness_n_per_m:.3g} N/m "
               f"(spectral radius {bad.spectral_radius:.4g}) within {span}{other}")
        return Admission(False, name, msg, overshoot_limit_pct, worst, preds, ident)
    if worst is not None and worst > overshoot_limit_pct:
        at = max((p for p in checked if p.overshoot_pct is not None), key=lambda p: p.overshoot_pct or 0.0)
        msg = (f"{name} would overshoot a step by {worst:.0f} % (limit {overshoot_limit_pct:g} %) at a series stiffness of "
               f"{at.series_stiffness_n_per_m:.3g} N/m within {span}{other}")
        return Admission(False, name, msg, overshoot_limit_pct, worst, preds, ident)
    worst_txt = "no overshoot" if not worst else f"at most {worst:.1f} % overshoot"
    return Admission(True, name, f"{name}: stable with {worst_txt} predicted for {span}", overshoot_limit_pct, worst, preds, ident)
