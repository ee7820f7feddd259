"""The paper's plant: closed-loop piezo, cantilever and the linear fibril of eq. 3 with eq. 19.

States (deviations from the slack position s0, where the fibril is just taut at zero force):

    q      piezo position − s0            q'' = ωn² (v − q) − 2 ζ ωn q'      (v = command − s0)
    x_el   elastic fibril elongation      M x_el'' + D x_el' + K x_el = f    (eq. 3)
    x_ext  plastic extension              x_ext' = K_e f                     (eq. 19)
    f      = K_c (q − x_el − x_ext)                                          (eq. 1–2)

The whole system is linear and time invariant, so it is discretised exactly once (ZOH on the
piezo command, matrix exponential of the augmented system): no integration error at any
stiffness. The fibril's fast pole near −5000 rad/s needs that; forward Euler at 1 kHz would
diverge.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg import expm


class PiezoParams(BaseModel):
    """Closed-loop piezo stage (PI P-601 on its strain gauge) as a second-order low-pass."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    bandwidth_hz: float = Field(150.0, gt=0, le=1e4, description="−3 dB bandwidth [Hz]")
    damping: float = Field(0.7, gt=0, le=5, description="damping ratio ζ")

    def natural_frequency_rad_s(self) -> float:
        """ωn giving the −3 dB bandwidth for the damping ratio."""
        z2 = self.damping ** 2
        ratio = math.sqrt(1 - 2 * z2 + math.sqrt(4 * z2 * z2 - 4 * z2 + 2))
        return 2 * math.pi * self.bandwidth_hz / ratio


class LinearFibrilParams(BaseModel):
    """The paper's fibril, Table 1: M_f x'' + D_f x' + K_f x = f (eq. 3), plastic K_e (eq. 19)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kf_n_per_m: float = Field(0.33, gt=0, le=1e3, description="spring coefficient K_f [N/m]")
    df_ns_per_m: float = Field(0.05, gt=0, le=1e3, description="damper coefficient D_f [N·s/m]")
    mf_kg: float = Field(1e-5, gt=0, le=1.0, description="mass coefficient M_f [kg]")
    ke_m_per_n_s: float = Field(0.33, ge=0, le=1e3, description="extension coefficient K_e [m/(N·s)] of eq. 19")

    def with_error(self, model_error: float) -> LinearFibrilParams:
        """True parameters = these × (1 + model_error) (the paper's Case 2 is 0.2); K_e unchanged."""
        g = 1.0 + model_error
        return self.model_copy(update={
            "kf_n_per_m": self.kf_n_per_m * g, "df_ns_per_m": self.df_ns_per_m * g, "mf_kg": self.mf_kg * g,
        })


def continuous_matrices(
    piezo: PiezoParams, fibril: LinearFibrilParams, kc_n_per_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(A, B) of the continuous plant, state [q, q', x_el, x_el', x_ext], input v."""
    wn = piezo.natural_frequency_rad_s()
    z = piezo.damping
    m, d, k, ke = fibril.mf_kg, fibril.df_ns_per_m, fibril.kf_n_per_m, fibril.ke_m_per_n_s
    kc = kc_n_per_m
    a = np.array([
        [0.0, 1.0, 0.0, 0.0, 0.0],
        [-wn * wn, -2 * z * wn, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0, 0.0],
        [kc / m, 0.0, -(k + kc) / m, -d / m, -kc / m],
        [ke * kc, 0.0, -ke * kc, 0.0, -ke * kc],
    ])
    b = np.array([0.0, wn * wn, 0.0, 0.0, 0.0])
    return a, b


def discretise(a: NDArray[np.float64], b: NDArray[np.float64], period_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact ZOH: expm([[A, B], [0, 0]]·T) = [[Φ, Γ], [0, 1]]."""
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a
    aug[:n, n] = b
    e = expm(aug * period_s)
    return e[:n, :n].copy(), e[:n, n].copy()


class PaperPlant:
    """True state of the paper's rig, advanced one period per call with the command held."""

    def __init__(
        self,
        piezo: PiezoParams,
        fibril: LinearFibrilParams,
        kc_n_per_m: float,
        period_s: float,
        slack_position_m: float,
    ) -> None:
        self.kc = kc_n_per_m
        self.kf = fibril.kf_n_per_m
        self.s0 = slack_position_m
        self.period_s = period_s
        a, b = continuous_matrices(piezo, fibril, kc_n_per_m)
        self.phi, self.gamma = discretise(a, b, period_s)
        p, g = self.phi, self.gamma
        # Row coefficients as plain floats in one flat tuple (one unpack per tick); the piezo
        # rows do not depend on the fibril, so they keep only their three terms.
        coef = [float(p[0, 0]), float(p[0, 1]), float(g[0]), float(p[1, 0]), float(p[1, 1]), float(g[1])]
        for i in (2, 3, 4):
            coef.extend(float(v) for v in (*p[i], g[i]))
        self._coef = tuple(coef)
        # Outputs as plain attributes rather than properties (the twin reads both every tick),
        # kept up to date by reset() and advance().
        self.x_p_m = 0.0
        """True piezo position [m]."""
        self.force_n = 0.0
        """True cantilever force [N]."""
        self.reset(slack_position_m)

    def reset(self, x_p_m: float) -> None:
        """At rest with the piezo at x_p_m: cantilever and fibril springs in series share the offset."""
        q = x_p_m - self.s0
        self.q, self.qd = q, 0.0
        self.x_el, self.v_el, self.x_ext = q * self.kc / (self.kf + self.kc), 0.0, 0.0
        self.x_p_m = q + self.s0
        self.force_n = self.kc * (q - self.x_el - self.x_ext)

    @property
    def coefficients(self) -> tuple[float, ...]:
        """The 24 update coefficients `advance` uses: piezo rows (Φ00, Φ01, Γ0, Φ10, Φ11, Γ1), then (Φi0…Φi4, Γi) for i = 2, 3, 4."""
        return self._coef

    @property
    def state(self) -> tuple[float, float, float, float, float]:
        """Present state (q, q', x_el, x_el', x_ext) [m, m/s, m, m/s, m], deviations from the slack position."""
        return (self.q, self.qd, self.x_el, self.v_el, self.x_ext)

    @property
    def elongation_m(self) -> float:
        """True fibril elongation (elastic + plastic) [m]."""
        return self.x_el + self.x_ext

    def advance(self, command_m: float) -> None:
        """One period with the piezo command held at command_m."""
        v = command_m - self.s0
        q, qd, xe, ve, xx = self.q, self.qd, self.x_el, self.v_el, self.x_ext
        (p0, p1, p2, p3, p4, p5,
         a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, c0, c1, c2, c3, c4, c5) = self._coef
        self.q = q1 = p0 * q + p1 * qd + p2 * v
        self.qd = p3 * q + p4 * qd + p5 * v
        self.x_el = xe1 = a0 * q + a1 * qd + a2 * xe + a3 * ve + a4 * xx + a5 * v
        self.v_el = b0 * q + b1 * qd + b2 * xe + b3 * ve + b4 * xx + b5 * v
        self.x_ext = xx1 = c0 * q + c1 * qd + c2 * xe + c3 * ve + c4 * xx + c5 * v
        self.x_p_m = q1 + self.s0
        self.force_n = self.kc * (q1 - xe1 - xx1)
