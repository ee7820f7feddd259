"""The console's robust force controller `auto`: identification at the preload, then a Q-filtered MEC on a spring.

A real fibril is close to a spring (plus slow creep) whose stiffness spans five decades over
samples, so the controller works on the series stiffness k_s of cantilever and fibril
(1/k_s = 1/K_c + 1/K_f) and normalises every gain by it. Per tick, in deviations from the
reference (x_p0, f0):

    shaped reference   y = M(s) (f_cmd − f0),   M(s) = 1/(τs + 1)³          (a smooth step, no overshoot)
    feed-forward       x_ff = P̂⁻¹(s) y / k̂_s = (y + 2ζ̂/ω̂_n ẏ + ÿ/ω̂_n²) / k̂_s  (the piezo inverted, half a period ahead)
    MEC (eq. 8–9)      f_cmp = Q(z) [k̂_s (x_p − x_p0) − (f − f0)],   Q: first-order low-pass at f_Q
    PI  (eq. 10)       x_fb = (K_p + K_i T z/(z − 1)) (f0 + y − f) / k̂_s
    command            x_p^cmd = x_p0 + x_ff + f_cmp/k̂_s + x_fb                  (eq. 4)

- The nominal fibril is a spring, so the feed-forward (eq. 5–7) and the estimator (eq. 9) are the
  gains 1/k̂_s and k̂_s: an exact inverse pair with no poles, stable at every K_c/K_f ratio.
- The estimator reads the measured piezo position, so the MEC sees only the fibril's departure
  from the nominal spring (stiffness error, creep), not the piezo's dynamics; Q(1) = 1 keeps the
  steady state exact for any stiffness ratio γ = k_s/k̂_s, and Q's roll-off keeps the loop stable
  where the paper's unfiltered MEC is not (γ ≳ 2). `robust_report` computes the margin.
- The feed-forward inverts the piezo's closed loop (second order, identified), so a step reaches
  the fibril as the smooth M(s) step, not as the piezo's own 5 % overshoot plus a kick.
- Anti-windup: the PI integrates conditionally at the travel ends; Q is a stable low-pass and
  cannot wind up.

Before its probe the controller runs on the settings' nominal (the planner puts the stiffest
fibril the sample can be there: γ ≤ 1, stable for any softer fibril). At `probe_at_s` it holds
the command and adds rectangular pulses (`Probe`), grows them until the force moves by about
`probe_force_fraction` of its value, fits the ticks (`controller.identify`), and goes on with the
identified stiffness and piezo — bumplessly, from the state it is in. An untrusted fit that is
still significant runs on its upper 2σ bound (never above the prior); one that is not keeps the
prior. With `on_untrusted="refuse"` an untrusted fit asks the loop to end the run (`refused`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from .identify import Identification, identify
from .params import ControllerKind, ControllerSettings
from .pi import PI

_HALF = 8
"""Ticks per half-period of the probe's pulses (the piezo settles in about 6 ms)."""
_LADDER_MAX = 10.0
"""Largest factor the probe grows its pulses by from one pulse to the next."""


def series_stiffness(kc_n_per_m: float, kf_n_per_m: float) -> float:
    """k_s = K_c K_f / (K_c + K_f) [N/m]: cantilever and fibril in series."""
    return kc_n_per_m * kf_n_per_m / (kc_n_per_m + kf_n_per_m)


def piezo_wn(bandwidth_hz: float, damping: float) -> float:
    """ω_n [rad/s] of a second-order low-pass with this −3 dB bandwidth and damping."""
    z2 = damping * damping
    return 2 * math.pi * bandwidth_hz / math.sqrt(1 - 2 * z2 + math.sqrt(4 * z2 * z2 - 4 * z2 + 2))


def shaping_matrices(tau_s: float, period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                              NDArray[np.float64], NDArray[np.float64]]:
    """(A, B) over one period and (A_h, B_h) over half a period of M(s) = 1/(τs + 1)³, state [y, ẏ, ÿ], input held."""
    if tau_s <= 0:
        z3 = np.zeros((3, 3))
        b = np.array([1.0, 0.0, 0.0])
        return z3, b, z3, b
    t3 = tau_s ** 3
    ac = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0 / t3, -3.0 * tau_s / t3, -3.0 * tau_s ** 2 / t3]])
    bc = np.array([0.0, 0.0, 1.0 / t3])
    out = []
    for h in (period_s, period_s / 2):
        aug = np.zeros((4, 4))
        aug[:3, :3] = ac
        aug[:3, 3] = bc
        e = expm(aug * h)
        out.append((e[:3, :3], e[:3, 3]))
    return out[0][0], out[0][1], out[1][0], out[1][1]


@dataclass(frozen=True)
class Probe:
    """Where and how large the identification probe is (ticks from the controller's reset)."""

    start_tick: int
    max_ticks: int
    force_fraction: float


class AutoController:
    """Robust force controller (`auto`): the same `reset`/`step` interface as the paper's three."""

    use_mec = False  # its f_cmp is the Q-filtered observer's, not the paper's MEC estimate

    __slots__ = (
        "kind", "settings", "period_s", "x_min", "x_max", "kc", "k_prior", "k", "inv_k", "pi", "alpha",
        "ki_norm", "kp_norm", "_a", "_b", "_ah", "_bh", "_s1", "_s2", "_s3", "c1", "c2", "wn_assumed",
        "zeta_assumed", "x_p0", "f0", "x_ff", "x_fb", "f_cmp", "f_hat", "_c", "_n", "_last_u", "probe",
        "_probing", "_p_i", "_p_q", "_p_u", "_p_f", "_p_hold", "_p_delta", "_p_base", "_p_dn",
        "_p_f0", "_p_sum", "_p_sq", "_p_cnt", "_p_sigma", "_p_sxy", "_p_sxx", "_p_pulses", "_p_stop", "identification", "phase", "refused", "_untrusted_refuse", "_trust",
    )

    def __init__(self, settings: ControllerSettings, period_s: float, x_min_m: float, x_max_m: float) -> None:
        if not x_min_m < x_max_m:
            raise ValueError("x_min_m must be below x_max_m")
        tun = settings.auto
        nom = settings.nominal
        self.kind = ControllerKind.AUTO
        self.settings = settings
        self.period_s = period_s
        self.x_min = x_min_m
        self.x_max = x_max_m
        self.kc = nom.kc_n_per_m
        self.k_prior = series_stiffness(nom.kc_n_per_m, nom.kf_n_per_m)
        self.alpha = math.exp(-2 * math.pi * tun.q_bandwidth_hz * period_s)
        self.ki_norm = tun.ki_per_s
        self.kp_norm = tun.kp
        self.pi = PI(0.0, 0.0, period_s)
        a, b, ah, bh = shaping_matrices(tun.shaping_time_s, period_s)
        self._a = tuple(float(v) for v in a.ravel())
        self._b = tuple(float(v) for v in b)
        self._ah = tuple(float(v) for v in ah.ravel())
        self._bh = tuple(float(v) for v in bh)
        self.wn_assumed = piezo_wn(tun.piezo_bandwidth_hz, tun.piezo_damping)
        self.zeta_assumed = tun.piezo_damping
        self._trust = tun.trust_rel_uncertainty
        self._untrusted_refuse = tun.on_untrusted == "refuse"
        self.probe: Probe | None = None
        if tun.probe and tun.probe_at_s is not None:
            halves = max(3, int(round(tun.probe_max_s / period_s)) // _HALF)
            halves -= 1 - halves % 2  # an odd number of halves: baseline, then pulse and rest pairs, ending at rest
            self.probe = Probe(int(round(tun.probe_at_s / period_s)), halves * _HALF, tun.probe_force_fraction)
        n = self.probe.max_ticks if self.probe else 1
        self._p_q = np.zeros(n)
        self._p_u = np.zeros(n)
        self._p_f = np.zeros(n)
        self.identification: Identification | None = None
        self.reset(0.0, 0.0)

    # -- state -----------------------------------------------------------------------------
    def _use(self, k: float, wn: float, zeta: float) -> None:
        self.k = k
        self.inv_k = 1.0 / k
        self.pi.kp = self.kp_norm / k
        # On the prior the fibril may be far softer than the nominal (γ ≪ 1): the MEC alone then
        # approaches the command without overshoot, an integral beside it would make it ring.
        self.pi.ki_ts = 0.0
        self.c1 = 2.0 * zeta / wn
        self.c2 = 1.0 / (wn * wn)

    def _anchor(self, x_ref: float, f_ref: float, u_now: float) -> None:
        """Take (x_ref, f_ref) as the reference with the command at u_now: the next tick continues from here."""
        self.x_p0 = x_ref
        self.f0 = f_ref
        self._s1 = self._s2 = self._s3 = 0.0
        self._c = 0.0
        self.pi.reset(u_now - x_ref)

    def reset(self, x_p0: float, f0: float) -> None:
        """Start a test from rest at piezo position x_p0 [m] and force f0 [N], on the prior nominal."""
        self._use(self.k_prior, self.wn_assumed, self.zeta_assumed)
        self._anchor(x_p0, f0, x_p0)
        self._n = 0
        self._last_u = x_p0
        self._probing = False
        self.identification = None
        self.phase = "prior"
        self.refused: str | None = None
        self.x_ff = self.x_fb = self.f_cmp = 0.0
        self.f_hat = f0

    # -- the law ---------------------------------------------------------------------------
    def step(self, f_cmd: float, f_res: float, x_p_res: float) -> float:
        """Piezo position command [m] for this tick."""
        n = self._n
        self._n = n + 1
        probe = self.probe
        if probe is not None and (self._probing or n == probe.start_tick):
            if not self._probing:
                self._start_probe(f_res)
            u = self._probe_step(f_res, x_p_res)
            self._last_u = u
            return u
        x_p0 = self.x_p0
        f0 = self.f0
        r = f_cmd - f0
        s1, s2, s3 = self._s1, self._s2, self._s3
        a, b, ah, bh = self._a, self._b, self._ah, self._bh
        # Shaped reference half a period ahead (the command is held over the coming period).
        y = ah[0] * s1 + ah[1] * s2 + ah[2] * s3 + bh[0] * r
        yd = ah[3] * s1 + ah[4] * s2 + ah[5] * s3 + bh[1] * r
        ydd = ah[6] * s1 + ah[7] * s2 + ah[8] * s3 + bh[2] * r
        inv_k = self.inv_k
        x_ff = (y + self.c1 * yd + self.c2 * ydd) * inv_k
        e = f0 + s1 - f_res
        self._s1 = a[0] * s1 + a[1] * s2 + a[2] * s3 + b[0] * r
        self._s2 = a[3] * s1 + a[4] * s2 + a[5] * s3 + b[1] * r
        self._s3 = a[6] * s1 + a[7] * s2 + a[8] * s3 + b[2] * r
        self.f_hat = f_hat = self.k * (x_p_res - x_p0) + f0
        al = self.alpha
        self._c = c = al * self._c + (1.0 - al) * (f_hat - f_res)
        self.f_cmp = c
        base = x_p0 + x_ff + c * inv_k
        x_min = self.x_min
        x_max = self.x_max
        self.x_fb = x_fb = self.pi.step(e, x_min - base, x_max - base)
        self.x_ff = base - x_p0
        u = base + x_fb
        if u > x_max:
            u = x_max
        elif u < x_min:
            u = x_min
        self._last_u = u
        return u

    def assume_identified(self, k_series_n_per_m: float) -> None:
        """Run from now on as after a trusted probe that found this series stiffness (predictions, tests)."""
        self.probe = None
        self._use(k_series_n_per_m, self.wn_assumed, self.zeta_assumed)
        self.pi.ki_ts = self.ki_norm * self.period_s * self.inv_k
        self.phase = "identified"

    # -- the probe -------------------------------------------------------------------------
    def _start_probe(self, f_res: float) -> None:
        assert self.probe is not None
        self._probing = True
        self.phase = "probe"
        self._p_i = 0
        self._p_hold = self._last_u
        self._p_f0 = f_res
        self._p_sum = self._p_sq = 0.0
        self._p_cnt = 0
        self._p_dn = f_res
        self._p_sigma = 0.0
        self._p_sxy = self._p_sxx = 0.0
        self._p_pulses = 0
        self._p_stop = False
        target = self.probe.force_fraction * abs(f_res)
        # The prior is the stiffest plausible spring: this first pulse moves the force by at most 0.8 × the target
        # (the margin covers the piezo's own overshoot of a step).
        self._p_delta = 0.8 * target / self.k_prior if target > 0 else 1e-9

    def _probe_step(self, f_res: float, x_p_res: float) -> float:
        """Pulses of height δ: a rest half (the baseline), then pulse and rest halves, ending on a rest half.

        After each pulse the evidence so far (k = Σ Δf δ / Σ δ², with its standard uncertainty
        from the baseline's noise) sets the next height to 0.8 × target / (k + 2σ_k): the probe
        grows as fast as the evidence allows and stays within its force budget with ~98 %
        confidence. It stops early once σ_k is half the trust limit of the estimate's lower bound k − 2σ_k.
        """
        probe = self.probe
        assert probe is not None
        i = self._p_i
        self._p_i = i + 1
        self._p_q[i] = x_p_res
        self._p_f[i] = f_res
        half = i // _HALF
        pos = i % _HALF
        up = half % 2 == 1
        if half == 0:
            # The baseline's spread about its mean: the force noise the pulses must stand out of.
            self._p_sq += f_res
            self._p_sxx += f_res * f_res
            if pos == _HALF - 1:
                m = self._p_sq / _HALF
                var = (self._p_sxx - _HALF * m * m) / (_HALF - 1)
                self._p_sigma = math.sqrt(var) if var > 0 else 0.0
                self._p_sq = self._p_sxx = 0.0
        # Mean force over the last 3 ticks of each half: the level the pulse settled to.
        if pos >= _HALF - 3:
            self._p_sum += f_res
            self._p_cnt += 1
        if pos == _HALF - 1:
            level = self._p_sum / self._p_cnt
            self._p_sum = 0.0
            self._p_cnt = 0
            if not up:
                self._p_dn = level
                if self._p_stop:
                    self._p_u[i] = self._p_hold
                    self._finish_probe(i + 1, f_res, x_p_res)
                    return self._p_hold
            else:
                d = self._p_delta
                self._p_sxy += (level - self._p_dn) * d
                self._p_sxx += d * d
                self._p_pulses += 1
                k = self._p_sxy / self._p_sxx
                sk = self._p_sigma * 0.8165 / math.sqrt(self._p_sxx)  # σ of a difference of 3-tick means
                target = probe.force_fraction * abs(self._p_f0)
                nxt = d
                if target > 0:
                    k_ub = k + 2.0 * sk
                    nxt = _LADDER_MAX * d if k_ub <= 0 else min(_LADDER_MAX * d, 0.8 * target / k_ub)
                    self._p_delta = nxt
                left = probe.max_ticks - (i + 1)
                settled = 0.8 <= nxt / d <= 1.25
                if (self._p_pulses >= 2 and settled and sk <= 0.5 * self._trust * (k - 2.0 * sk)) or left < 3 * _HALF:
                    self._p_stop = True
        u = self._p_hold + (self._p_delta if up else 0.0)
        if u > self.x_max:
            u = self.x_max
        self._p_u[i] = u
        if i + 1 >= probe.max_ticks:
            u = self._p_hold
            self._p_u[i] = u
            self._finish_probe(i + 1, f_res, x_p_res)
        return u

    def _finish_probe(self, n: int, f_res: float, x_p_res: float) -> None:
        self._probing = False
        ident = identify(self._p_q[:n], self._p_u[:n], self._p_f[:n], self.period_s, self.kc,
                         force_at_probe_n=self._p_f0, amplitude_m=self._p_delta,
                         trust_rel_uncertainty=self._trust, piezo_wn_rad_s=self.wn_assumed)
        self.identification = ident
        wn, zeta = self.wn_assumed, self.zeta_assumed
        if ident.piezo_trusted and ident.piezo_natural_frequency_rad_s and ident.piezo_damping:
            wn, zeta = ident.piezo_natural_frequency_rad_s, ident.piezo_damping
        ks, sd = ident.series_stiffness_n_per_m, ident.series_stiffness_sd_n_per_m or 0.0
        if ident.trusted and ks:
            # One standard uncertainty above the estimate: a nominal slightly stiffer than the fibril
            # (γ ≤ 1) approaches the command from below instead of overshooting it.
            self._use(min(self.k_prior, ks + sd), wn, zeta)
            self.pi.ki_ts = self.ki_norm * self.period_s * self.inv_k
            self.phase = "identified"
        elif ident.upper_bound_n_per_m is not None:
            # Significant but not precise: the upper 2σ bound is still a spring at least as stiff as the
            # fibril (γ ≤ 1, no overshoot) and far closer to it than the prior.
            self._use(min(self.k_prior, ident.upper_bound_n_per_m), wn, zeta)
            self.phase = "identified upper bound (not trusted)"
        else:
            self._use(self.k_prior, wn, zeta)
            self.phase = "prior (identification not trusted)"
        if not ident.trusted and self._untrusted_refuse:
            self.refused = f"the identification at the preload is not trusted: {ident.reason}"
        self._anchor(x_p_res, f_res, self._p_hold)

    # -- what a run stores -------------------------------------------------------------------
    def report(self) -> dict[str, Any]:
        """The controller's own account of the run (SI): the nominal it ran on and the identification."""
        return {
            "kind": self.kind.value,
            "phase": self.phase,
            "series_stiffness_in_use_n_per_m": self.k,
            "prior_series_stiffness_n_per_m": self.k_prior,
            "piezo_natural_frequency_in_use_rad_s": 1.0 / math.sqrt(self.c2),
            "probe_start_tick": self.probe.start_tick if self.probe else None,
            "identification": self.identification.as_dict() if self.identification else None,
            "refused": self.refused,
        }
