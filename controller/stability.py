"""Stability of the three controllers on a fibril whose stiffness differs from the nominal one.

The check linearises the loop about an operating point where the fibril has a known dynamic
compliance C(s) (a spring of tangent stiffness E·A/L0, or the paper's Kelvin–Voigt fibril):
cantilever and fibril in series give the force plant f = K_c/(1 + K_c C(s))·q behind the
closed-loop piezo (second order), all discretised exactly (ZOH), with the loop's one-period
delay (read, compute, command; the command acts from the next tick). The controller's filters,
PI and MEC are taken exactly as `TwoDofController` runs them (anti-windup inactive). The loop is
stable iff every eigenvalue of the closed-loop transition matrix lies inside the unit circle.

What it shows for a collagen fibril (k_f ≈ 0.019 N/m at the toe to 0.19 N/m linear, K_c = 5 N/m,
d = 200 nm, L0 = 50 µm, E_lin = 300 MPa):

- FB only and 2-DOF: the loop is the PI alone (the feed-forward sees only the command), stable
  for any nominal while K_p·k_s stays well below 1. The paper's gains give K_p·k_s ≤ 0.02 and
  K_i·k_s ≈ 0.7 s⁻¹ here: stable, but the feedback is slow. (A nominal much softer than the
  fibril makes the 2-DOF's feed-forward over-command by that ratio: an overshoot, not an
  instability, but enough to break a fibril.)
- The MEC closes a positive inner loop u ≈ FF·f_hat(x_p) = (FF_d·Est_d)·x_p through the nominal
  model, held in check by the negative path −FF·f. Discretising the feed-forward (eq. 5–7) and the
  estimator (eq. 9) separately leaves FF_d·Est_d ≠ 1: for a nominal K_f ≪ K_c its gain exceeds 1
  by up to 8 % at 1–10 Hz (K_f = 0.19 N/m), and a soft fibril cannot hold the loop in check — with
  the sample's nominal the MEC would be unstable over the whole toe-to-linear range. The law
  therefore builds the estimator as the exact discrete inverse of the feed-forward (eq. 9 is the
  analytic inverse of eq. 5–7), and that inner loop vanishes: stable from toe to linear with the
  sample's nominal, and the MEC's expected limit appears, the true plant several
  times stiffer than the nominal (2.4× for a nominal at the toe stiffness).
  `LoopModel(separate_zoh_estimator=True)` models the separate discretisation, for comparison.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from .laws import discretise_estimator, discretise_feedforward, estimator_tf
from .lti import DiscreteSS, tf2ss, zoh
from .params import ControllerKind, ControllerSettings, NominalModel

_PAPER = NominalModel()
PAPER_DAMPING_TIME_S = _PAPER.df_ns_per_m / _PAPER.kf_n_per_m
"""D_f/K_f of the paper's nominal fibril (Table 1) [s]."""
PAPER_MASS_TIME_S2 = _PAPER.mf_kg / _PAPER.kf_n_per_m
"""M_f/K_f of the paper's nominal fibril (Table 1) [s²]."""

Compliance = tuple[Sequence[float], Sequence[float]]
"""A fibril's dynamic compliance C(s) = x_f/f as (num, den) in s, highest power first [m/N]."""


def fibril_stiffness_n_per_m(diameter_m: float, length_m: float, modulus_pa: float) -> float:
    """Axial stiffness k_f = E·A/L0 with A = πd²/4 [N/m]."""
    if diameter_m <= 0 or length_m <= 0 or modulus_pa <= 0:
        raise ValueError("diameter, length and modulus must be positive")
    return modulus_pa * math.pi * diameter_m ** 2 / 4.0 / length_m


def sample_nominal(
    diameter_m: float,
    length_m: float,
    modulus_pa: float,
    kc_n_per_m: float = 5.0,
    damping_time_s: float = PAPER_DAMPING_TIME_S,
    mass_time_s2: float = PAPER_MASS_TIME_S2,
) -> NominalModel:
    """Nominal model for a sample: K_f = E·A/L0 [N/m], D_f and M_f scaled to keep the paper's time constants.

    Pass the modulus of the stiffest region the test reaches (E_lin for a test into the linear
    region) so the true plant is never stiffer than the nominal; `check_stability` says whether
    the chosen controller then holds over the test's stiffness range.
    """
    kf = fibril_stiffness_n_per_m(diameter_m, length_m, modulus_pa)
    return NominalModel(
        kc_n_per_m=kc_n_per_m, kf_n_per_m=kf, df_ns_per_m=kf * damping_time_s, mf_kg=kf * mass_time_s2,
    )


def separate_zoh_estimator(nominal: NominalModel, period_s: float) -> DiscreteSS:
    """Eq. 9 ZOH-discretised on its own, not as the inverse of the discrete feed-forward (the law does not use it)."""
    return zoh(*estimator_tf(nominal), period_s)


def piezo_natural_frequency_rad_s(bandwidth_hz: float, damping: float) -> float:
    """ωn of a second-order low-pass with the given −3 dB bandwidth [Hz] and damping ratio."""
    z2 = damping ** 2
    ratio = math.sqrt(1 - 2 * z2 + math.sqrt(4 * z2 * z2 - 4 * z2 + 2))
    return 2 * math.pi * bandwidth_hz / ratio


def spring_compliance(stiffness_n_per_m: float) -> Compliance:
    """C(s) = 1/k of a quasi-static spring."""
    return [1.0], [stiffness_n_per_m]


def kelvin_voigt_compliance(kf_n_per_m: float, df_ns_per_m: float, mf_kg: float) -> Compliance:
    """C(s) = 1/(M s² + D s + K) of the paper's fibril (eq. 3)."""
    return [1.0], [mf_kg, df_ns_per_m, kf_n_per_m]


def force_plant(
    compliance: Compliance, kc: float, period_s: float, bandwidth_hz: float, damping: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """ZOH (Φ, Γ, c_q, c_f) of piezo → cantilever + fibril: q = c_q·x, f = c_f·x, f = K_c/(1 + K_c C(s)) q."""
    wn = piezo_natural_frequency_rad_s(bandwidth_hz, damping)
    ap = np.array([[0.0, 1.0], [-wn * wn, -2.0 * damping * wn]])
    bp = np.array([0.0, wn * wn])
    cp = np.array([1.0, 0.0])
    num = np.asarray(compliance[0], float)
    den = np.asarray(compliance[1], float)
    # K_c den / (den + K_c num); a static gain has no state.
    f_num = np.trim_zeros(kc * den, "f")
    f_den = np.trim_zeros(np.polyadd(den, kc * num), "f")
    if f_den.size <= 1 and f_num.size <= 1:
        af, bf, cf, df = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), f_num[0] / f_den[0]
    else:
        af, bf, cf, df = tf2ss(f_num, f_den)
    nf = af.shape[0]
    a = np.zeros((2 + nf, 2 + nf))
    a[:2, :2] = ap
    a[2:, :2] = np.outer(bf.ravel(), cp) if nf else a[2:, :2]
    a[2:, 2:] = af
    b = np.concatenate([bp, np.zeros(nf)])
    aug = np.zeros((3 + nf, 3 + nf))
    aug[:-1, :-1] = a
    aug[:-1, -1] = b
    e = expm(aug * period_s)
    c_q = np.concatenate([cp, np.zeros(nf)])
    c_f = np.concatenate([float(np.squeeze(df)) * cp, cf.ravel() if nf else np.zeros(0)])
    return e[:-1, :-1], e[:-1, -1], c_q, c_f


@dataclass(frozen=True)
class LoopModel:
    """What the linearised loop assumes besides the controller: period, true cantilever, piezo."""

    period_s: float = 1e-3
    kc_n_per_m: float | None = None
    """true cantilever spring constant [N/m] (None: the nominal one)."""
    piezo_bandwidth_hz: float = 150.0
    piezo_damping: float = 0.7
    separate_zoh_estimator: bool = False
    """model the MEC with eq. 9 ZOH-discretised on its own (`separate_zoh_estimator`) instead of the law's exact inverse."""


class _Loop:
    """The controller's discrete matrices, built once, closed around any fibril."""

    def __init__(self, settings: ControllerSettings, loop: LoopModel) -> None:
        if not settings.kind.is_paper:
            raise ValueError(f"{settings.kind.value} is not one of the paper's controllers; its loop is "
                             "controller.prediction.auto_plant_matrix")
        self.settings = settings
        self.loop = loop
        self.kc = settings.nominal.kc_n_per_m if loop.kc_n_per_m is None else loop.kc_n_per_m
        self.ff = discretise_feedforward(settings.nominal, loop.period_s)
        make_est = separate_zoh_estimator if loop.separate_zoh_estimator else discretise_estimator
        self.est = make_est(settings.nominal, loop.period_s)
        self._spring = force_plant(spring_compliance(1.0), 1.0, loop.period_s, loop.piezo_bandwidth_hz, loop.piezo_damping)

    def matrix(self, fibril: float | Compliance) -> NDArray[np.float64]:
        lp = self.loop
        if isinstance(fibril, (int, float)):
            # A spring adds no state: f = k_s q with k_s the series stiffness of cantilever and fibril.
            phi, gam, c_q, _ = self._spring
            c_f = c_q * (self.kc * fibril / (self.kc + fibril))
        else:
            phi, gam, c_q, c_f = force_plant(fibril, self.kc, lp.period_s, lp.piezo_bandwidth_hz, lp.piezo_damping)
        ff, est, st = self.ff, self.est, self.settings
        # Only the MEC puts the feed-forward filter and the estimator inside the loop; without it the
        # feed-forward sees the command alone, so its (stable) poles are no property of the loop.
        use_mec = use_ff = st.kind is ControllerKind.TWO_DOF_MEC
        kp = st.gains.kp_m_per_n
        ki_ts = st.gains.ki_m_per_n_s * lp.period_s
        n_p = phi.shape[0]
        n_f, n_e = (ff.a.shape[0], est.a.shape[0]) if use_mec else (0, 0)
        n = n_p + n_f + n_e + 1
        ip, i_f, i_e, i_i = slice(0, n_p), slice(n_p, n_p + n_f), slice(n_p + n_f, n - 1), n - 1
        # Row vectors (over the whole state) of this tick's signals.
        q = np.zeros(n)
        q[ip] = c_q
        f = np.zeros(n)
        f[ip] = c_f
        f_cmp = np.zeros(n)
        if use_mec:
            f_cmp[i_e] = est.c
            f_cmp += est.d * q - f
        x_ff = np.zeros(n)
        if use_ff:
            x_ff[i_f] = ff.c
            x_ff += ff.d * f_cmp
        integ = np.zeros(n)
        integ[i_i] = 1.0
        u = x_ff - (kp + ki_ts) * f + integ
        a = np.zeros((n, n))
        a[ip, ip] = phi
        a[ip] += np.outer(gam, u)
        if use_mec:
            a[i_f, i_f] = ff.a
            a[i_f] += np.outer(ff.b, f_cmp)
            a[i_e, i_e] = est.a
            a[i_e] += np.outer(est.b, q)
        a[i_i] = integ - ki_ts * f
        return a

    def radius(self, fibril: float | Compliance) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.matrix(fibril)))))


def closed_loop_matrix(
    settings: ControllerSettings, fibril: float | Compliance, loop: LoopModel = LoopModel()
) -> NDArray[np.float64]:
    """Transition matrix of the linearised loop for a fibril stiffness [N/m] or compliance C(s).

    State [piezo (+ fibril), FF filter, estimator, PI integral] (the filters only with the MEC, the
    only law that feeds them from the measurements); the command computed from this tick's
    measurements acts from the next tick, as in the console's loop.
    """
    return _Loop(settings, loop).matrix(fibril)


def spectral_radius(settings: ControllerSettings, fibril: float | Compliance, loop: LoopModel = LoopModel()) -> float:
    """Largest |eigenvalue| of the linearised loop (< 1: stable) for a fibril stiffness [N/m] or compliance."""
    return _Loop(settings, loop).radius(fibril)


def _unstable_ranges(lp: _Loop, k_lo: float, k_hi: float, points: int) -> tuple[list[tuple[float, float]], float]:
    ks = np.geomspace(k_lo, k_hi, points) if k_hi > k_lo else np.array([k_lo])
    radii = [lp.radius(float(k)) for k in ks]
    bad = [r >= 1.0 for r in radii]

    def edge(a: float, b: float, bad_at_a: bool) -> float:
        lo, hi = math.log(a), math.log(b)
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if (lp.radius(math.exp(mid)) >= 1.0) == bad_at_a:
                lo = mid
            else:
                hi = mid
        return math.exp(hi if bad_at_a else lo)

    out: list[tuple[float, float]] = []
    start: float | None = float(ks[0]) if bad[0] else None
    for i in range(1, len(ks)):
        if bad[i] and not bad[i - 1]:
            start = edge(float(ks[i - 1]), float(ks[i]), False)
        elif bad[i - 1] and not bad[i]:
            assert start is not None
            out.append((start, edge(float(ks[i - 1]), float(ks[i]), True)))
            start = None
    if start is not None:
        out.append((start, float(ks[-1])))
    return out, max(radii)


def unstable_ranges(
    settings: ControllerSettings, k_lo: float, k_hi: float, points: int = 49, loop: LoopModel = LoopModel()
) -> list[tuple[float, float]]:
    """Fibril stiffness intervals [N/m] within [k_lo, k_hi] where the loop is unstable (edges refined by bisection)."""
    if not 0 < k_lo <= k_hi:
        raise ValueError("need 0 < k_lo <= k_hi")
    return _unstable_ranges(_Loop(settings, loop), k_lo, k_hi, points)[0]


@dataclass(frozen=True)
class StabilityReport:
    """Whether a controller stays stable for every fibril stiffness in [k_min, k_max] [N/m]."""

    kind: str
    stable: bool
    k_min_n_per_m: float
    k_max_n_per_m: float
    nominal_kf_n_per_m: float
    max_spectral_radius: float
    unstable_ranges_n_per_m: list[tuple[float, float]]
    """stiffness intervals inside [k_min, k_max] where the loop is unstable."""
    message: str

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def check_stability(
    settings: ControllerSettings, k_min: float, k_max: float, points: int = 49, loop: LoopModel = LoopModel()
) -> StabilityReport:
    """Check the loop over the fibril stiffness range a test will cross (e.g. toe to linear region) [N/m]."""
    if not 0 < k_min <= k_max:
        raise ValueError("need 0 < k_min <= k_max")
    bad, radius = _unstable_ranges(_Loop(settings, loop), k_min, k_max, points)
    kn = settings.nominal.kf_n_per_m
    name = settings.kind.value
    if not bad:
        message = f"{name}: stable for fibril stiffness {k_min:.3g}–{k_max:.3g} N/m (nominal K_f {kn:.3g} N/m)"
    else:
        spans = ", ".join(f"{a:.3g}–{b:.3g} N/m" + (f" ({a / kn:.2g}–{b / kn:.2g}× nominal)" if math.isfinite(b / kn) else "")
                          for a, b in bad)
        message = f"{name}: unstable for fibril stiffness {spans}; nominal K_f {kn:.3g} N/m"
    return StabilityReport(
        kind=name, stable=not bad, k_min_n_per_m=k_min, k_max_n_per_m=k_max, nominal_kf_n_per_m=kn,
        max_spectral_radius=radius, unstable_ranges_n_per_m=bad, message=message,
    )


def stiffness_ratio_limit(
    settings: ControllerSettings, ratio_max: float = 1e3, loop: LoopModel = LoopModel()
) -> float | None:
    """Smallest true/nominal fibril stiffness ratio ≥ 1 at which the loop goes unstable (None up to ratio_max)."""
    kn = settings.nominal.kf_n_per_m
    bad = unstable_ranges(settings, kn, kn * ratio_max, loop=loop)
    return None if not bad else bad[0][0] / kn
