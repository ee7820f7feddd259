"""Strain (extension) control: hold or ramp the fibril's extension x_f = x_p − f/K_c, not a force.

The paper's controllers and `auto` hold a force. A stress-relaxation or strain-cycling test holds
the fibril's extension instead: the piezo position minus the cantilever's deflection,

    x_f = x_p − f/K_c,    strain ε = (x_f − x_f0)/L0.

The law, per tick, in deviations from the start (x_p0, f0), with r = L0·ε_ref(t + 3τ) the program's
extension read 3τ ahead (docs/controllers.md#strain-control):

    zero               z = mean of x_p − x_p0 − (f − f0)/K_c while the program still holds 0 (at most 0.2 s),
                       the piezo held at x_p0 meanwhile
    shaped reference   y = M(s) r,   M(s) = 1/(τs + 1)³, τ = 1.5 ms              (its mean delay 3τ is the lead)
    feed-forward       x_ff = P̂⁻¹(s) y = y + 2ζ/ω_n ẏ + ÿ/ω_n²                  (the piezo inverted, half a period ahead)
    deflection         x_d = L(z⁻¹) (f − f0)/K_c,   L first-order low-pass at 100 Hz  (the cantilever's share of x_p)
    PI                 x_fb = K_i T z/(z − 1) (y + z − (x_p − x_p0 − (f − f0)/K_c)),   K_i = 40 s⁻¹, K_p = 0,
                       integrating only while |r − y − 3τẏ| ≤ 1 nm (a hold, or a ramp at its rate)
    command            x_p^cmd = x_p0 + z + x_ff + x_d + x_fb

- With the deflection term the loop from x_fb to the extension has DC gain 1 whatever the fibril:
  x_f = (1 − g) P x_fb/(1 − g L P), g = K_f/(K_c + K_f) < 1, P the piezo's closed loop (|P| ≤ 1 for
  ζ ≥ 1/√2, |L| ≤ 1), so the deflection loop is stable by the small-gain theorem at every K_c/K_f
  ratio; its lag makes a step overshoot once g passes ~0.5 (K_f ≳ K_c), 3 % at K_f = 2 K_c, which
  the planner refuses beyond.
- The feed-forward inverts the piezo's closed loop (second order, 150 Hz, ζ 0.7 by default), so
  the extension follows the shaped reference without the piezo's lag.
- K_p = 0: the measured extension carries the position noise and the force noise over K_c
  (≈ 0.67 nm with the twin's sensors), a proportional path would put it on the piezo unfiltered;
  the integral (crossover ≈ 6 Hz, far below the piezo) averages it.
- Anti-windup: conditional integration at the travel ends (the `PI`).

`f_watch` is what the rupture detector takes for a command: the largest force since the shaped extension
reference last fell. While the reference holds or rises a force that falls by half within a few
ticks is a break; while it falls (unloading on purpose) the force falls with it and is not.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from .commands import Program
from .pi import PI
from .robust import piezo_wn, shaping_matrices


class StrainTuning(BaseModel):
    """Tuning of the strain (extension) controller; gains are on extension, dimensionless or per second."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    ki_per_s: float = Field(40.0, ge=0, le=300, description="integral gain K_i of the PI on the extension error [1/s]")
    kp: float = Field(0.0, ge=0, le=0.5, description="proportional gain K_p on the extension error (dimensionless)")
    shaping_time_s: float = Field(1.5e-3, ge=0, le=0.5, description="time constant τ of the reference shaping 1/(τs + 1)³ [s]")
    piezo_bandwidth_hz: float = Field(150.0, gt=0, le=1e4, description="piezo −3 dB bandwidth the feed-forward inverts [Hz]")
    piezo_damping: float = Field(0.7, gt=0, le=5, description="piezo damping ratio the feed-forward inverts")
    deflection_filter_hz: float = Field(
        100.0, gt=0, le=1e4, description="corner of the first-order low-pass on the measured deflection f/K_c [Hz]")
    zero_average_s: float = Field(
        0.2, ge=0, le=60, description="longest the strain zero is averaged over while the program holds strain 0 [s]")
    settled_band_m: float = Field(
        1e-9, gt=0, le=1e-6, description="the PI acts while the shaped reference is within this of the program's [m]")


class StrainController:
    """Holds or ramps the fibril's extension; `step(eps_ref, f, x_p)` takes the strain reference, not a force."""

    mode = "strain"
    use_mec = False
    refused: str | None = None

    __slots__ = ("tuning", "period_s", "x_min", "x_max", "kc", "length_m", "pi", "_a", "_b", "_ah", "_bh", "c1", "c2", "_band",
                 "_alpha", "_xd", "_inv_kc", "_z", "_zn", "_zn_max", "_zeroing",
                 "_lead_s", "_program", "_n",
                 "x_p0", "f0", "_s1", "_s2", "_s3", "x_ff", "x_fb", "f_cmp", "f_hat", "f_watch", "x_f_err")

    def __init__(self, tuning: StrainTuning, kc_n_per_m: float, length_m: float, period_s: float,
                 x_min_m: float, x_max_m: float, program: Program | None = None) -> None:
        if not x_min_m < x_max_m:
            raise ValueError("x_min_m must be below x_max_m")
        if not (kc_n_per_m > 0 and length_m > 0 and period_s > 0):
            raise ValueError("K_c, L0 and the period must be positive")
        self.tuning = tuning
        self.period_s = period_s
        self.x_min = x_min_m
        self.x_max = x_max_m
        self.kc = kc_n_per_m
        self.length_m = length_m
        self.pi = PI(tuning.kp, tuning.ki_per_s, period_s)
        a, b, ah, bh = shaping_matrices(tuning.shaping_time_s, period_s)
        self._a = tuple(float(v) for v in a.ravel())
        self._b = tuple(float(v) for v in b)
        self._ah = tuple(float(v) for v in ah.ravel())
        self._bh = tuple(float(v) for v in bh)
        wn = piezo_wn(tuning.piezo_bandwidth_hz, tuning.piezo_damping)
        self.c1 = 2.0 * tuning.piezo_damping / wn
        self.c2 = 1.0 / (wn * wn)
        self._band = tuning.settled_band_m
        self._alpha = math.exp(-2.0 * math.pi * tuning.deflection_filter_hz * period_s)
        self._inv_kc = 1.0 / kc_n_per_m
        self._zn_max = max(1, int(round(tuning.zero_average_s / period_s)))
        # The program read 3τ ahead (M(s) delays a ramp by 3τ, its mean delay): steps are centred on their time and
        # ramps arrive on time. Its own copy, so that its cursor does not move the loop's.
        self._lead_s = 3.0 * tuning.shaping_time_s
        self._program = None if program is None else Program(program.segments)
        self.reset(0.0, 0.0)

    def reset(self, x_p0: float, f0: float) -> None:
        """Start from rest at piezo position x_p0 [m] and force f0 [N]: that extension is strain 0."""
        self.x_p0 = x_p0
        self.f0 = f0
        self._s1 = self._s2 = self._s3 = 0.0
        self.pi.reset()
        self.x_ff = self.x_fb = self.f_cmp = 0.0
        self.f_hat = f0
        self.f_watch = f0
        self.x_f_err = 0.0
        self._xd = 0.0
        self._z = 0.0
        self._zn = 0
        self._zeroing = True
        self._n = 0

    def report(self) -> dict[str, Any] | None:
        """The law and its tuning, stored with the run."""
        return {"mode": "strain", "law": "shaped piezo-inverting feed-forward + measured deflection f/K_c + PI on extension",
                "kc_n_per_m": self.kc, "length_m": self.length_m, **self.tuning.model_dump()}

    def step(self, eps_ref: float, f_res: float, x_p_res: float) -> float:
        """Piezo position command [m] for this tick, holding the strain `eps_ref` (a fraction, from the start)."""
        n = self._n
        self._n = n + 1
        prog = self._program
        r = (eps_ref if prog is None else prog.value(n * self.period_s + self._lead_s)) * self.length_m
        s1, s2, s3 = self._s1, self._s2, self._s3
        a, b, ah, bh = self._a, self._b, self._ah, self._bh
        y = ah[0] * s1 + ah[1] * s2 + ah[2] * s3 + bh[0] * r
        yd = ah[3] * s1 + ah[4] * s2 + ah[5] * s3 + bh[1] * r
        ydd = ah[6] * s1 + ah[7] * s2 + ah[8] * s3 + bh[2] * r
        # The deflection, through a first-order low-pass: the force reading's noise over K_c is twice the
        # position's on the twin, and the piezo would pass it to the fibril unfiltered.
        al = self._alpha
        self._xd = x_d = al * self._xd + (1.0 - al) * (f_res - self.f0) * self._inv_kc
        x_p0 = self.x_p0
        x_f = x_p_res - x_p0 - (f_res - self.f0) * self._inv_kc
        if self._zeroing:
            if r == 0.0 and self._zn < self._zn_max:
                # Strain zero: the piezo holds still at the start while the extension it holds is averaged (one
                # noisy reading would offset the whole test by up to 3σ).
                self._zn = n = self._zn + 1
                self._z += (x_f - self._z) / n
                if f_res > self.f_watch:
                    self.f_watch = f_res
                self.x_ff = self.x_fb = 0.0
                return x_p0
            self._zeroing = False
        z = self._z
        self.x_f_err = e = s1 + z - x_f
        # The PI acts once the shaped reference has caught up with the program's (on a hold, or a ramp at its rate:
        # r − y − 3τẏ is 0 on both): on a step's edge the error is the piezo's and the deflection's transient, which the
        # feed-forward and x_d carry out by themselves, and integrating it would leave a slow tail.
        if not -self._band <= r - s1 - self._lead_s * s2 <= self._band:
            e = 0.0
        self._s1 = a[0] * s1 + a[1] * s2 + a[2] * s3 + b[0] * r
        self._s2 = a[3] * s1 + a[4] * s2 + a[5] * s3 + b[1] * r
        self._s3 = a[6] * s1 + a[7] * s2 + a[8] * s3 + b[2] * r
        base = x_p0 + z + y + self.c1 * yd + self.c2 * ydd + x_d
        x_min = self.x_min
        x_max = self.x_max
        self.x_fb = x_fb = self.pi.step(e, x_min - base, x_max - base)
        self.x_ff = base - x_p0
        if self._s1 < s1 - 1e-12 or f_res > self.f_watch:  # the shaped reference fell this tick (by over 1 pm)
            self.f_watch = f_res
        u = base + x_fb
        if u > x_max:
            return x_max
        if u < x_min:
            return x_min
        return u
