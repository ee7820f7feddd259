"""A realistic fibril for the twin: toe–linear spring, Prony creep, flow, viscoplastic slip, rupture.

Series elements share one stress σ = F/A (A = πd²/4); their strains add (docs/simulation.md, the realistic twin):

    ε = ΔL/L0 = ε_e + Σ_i ε_i + ε_M + ε_p

    spring     σ = A_t (e^{B ε_e} − 1)             for ε_e ≤ ε*   (B = ln(E_lin/E_0)/ε*, A_t = E_0/B)
               σ = σ* + E_lin (ε_e − ε*)             above ε*       (C¹ at ε*)
    Prony KV   dε_i/dt = (J_i σ − ε_i)/τ_i
    flow       dε_M/dt = σ/η_M
    slip       dε_p/dt = max(0, σ − σ_y)/η_p         (irreversible)
    rupture    σ → 0 for good once σ > σ_f or ε > ε_f

Kinematics: F = K_c δ and z = ΔL + δ, with z the piezo position above the slack position
(z = 0: the fibril is just taut at zero force). The fibril carries no compression: when z is
below its rest length the force is zero.

Time stepping: the piezo (same closed-loop second-order model as `PaperPlant`) is discretised
exactly once (ZOH). The viscous strains are updated exactly for a stress that varies linearly
over the period (first-order hold; for a constant stress the KV update is the notes'
ε_i ← a_i ε_i + (1 − a_i) J_i σ). That makes the new strains affine in the end-of-period
stress σ₁, so each tick solves one monotone scalar equation for ε_e,

    L0 ε_e + (A/K_c + L0 β) σ(ε_e) + L0 h_p max(0, σ(ε_e) − σ_y) = z − L0 ε_hist,

by Newton's method inside a shrinking bisection bracket [0, (z − L0 ε_hist)/L0] (plain floats).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .paper_plant import PiezoParams, discretise

_MAX_ITER = 60


class RealisticFibrilParams(BaseModel):
    """A hydrated collagen fibril (defaults: docs/simulation.md, plausible, not fitted)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    diameter_m: float = Field(200e-9, gt=0, le=1e-4, description="fibril diameter d [m]")
    length_m: float = Field(50e-6, gt=0, le=1e-2, description="initial (gauge) length L0 [m]")
    modulus_lin_pa: float = Field(300e6, gt=0, le=1e12, description="modulus E_lin of the linear region [Pa]")
    toe_modulus_ratio: float = Field(0.1, gt=0, le=1.0, description="E_0/E_lin: tangent modulus at zero strain over E_lin")
    toe_strain: float = Field(0.03, ge=0, le=1.0, description="end of the toe ε* (0 = linear from zero strain)")
    prony_tau_s: tuple[float, ...] = Field((0.1, 1.0, 10.0, 100.0), description="Kelvin–Voigt retardation times τ_i [s]")
    prony_compliance_ratio: tuple[float, ...] = Field(
        (0.05, 0.05, 0.10, 0.15), description="J_i·E_lin of each Kelvin–Voigt unit (dimensionless)"
    )
    flow_viscosity_pa_s: float | None = Field(2e12, gt=0, description="Maxwell flow viscosity η_M [Pa·s] (None = no flow)")
    yield_stress_pa: float | None = Field(60e6, gt=0, description="onset of viscoplastic slip σ_y [Pa] (None = no slip)")
    slip_viscosity_pa_s: float = Field(5e9, gt=0, description="viscoplastic slip viscosity η_p [Pa·s]")
    failure_stress_pa: float | None = Field(100e6, gt=0, description="rupture stress σ_f [Pa] (None = never)")
    failure_strain: float | None = Field(0.35, gt=0, description="rupture strain ε_f (None = never)")

    @model_validator(mode="after")
    def _check_prony(self) -> RealisticFibrilParams:
        if len(self.prony_tau_s) != len(self.prony_compliance_ratio):
            raise ValueError("one compliance ratio per Prony time constant")
        if any(not (t > 0 and math.isfinite(t)) for t in self.prony_tau_s):
            raise ValueError("Prony time constants must be positive and finite")
        if any(not (j >= 0 and math.isfinite(j)) for j in self.prony_compliance_ratio):
            raise ValueError("Prony compliance ratios must be non-negative and finite")
        return self

    @property
    def area_m2(self) -> float:
        """Cross-section A = πd²/4 [m²]."""
        return math.pi * self.diameter_m ** 2 / 4.0

    @property
    def has_toe(self) -> bool:
        """Whether the spring has an exponential toe (ε* > 0 and E_0 < E_lin)."""
        return self.toe_strain > 0 and self.toe_modulus_ratio < 1.0

    @property
    def toe_exponent(self) -> float:
        """B = ln(E_lin/E_0)/ε* (0 without a toe)."""
        return math.log(1.0 / self.toe_modulus_ratio) / self.toe_strain if self.has_toe else 0.0

    @property
    def toe_end_stress_pa(self) -> float:
        """σ* = A_t (E_lin/E_0 − 1), the stress at the end of the toe [Pa] (0 without a toe)."""
        if not self.has_toe:
            return 0.0
        e0 = self.modulus_lin_pa * self.toe_modulus_ratio
        return e0 / self.toe_exponent * (1.0 / self.toe_modulus_ratio - 1.0)

    def elastic_stress_pa(self, strain: float) -> float:
        """σ_e(ε_e) of the toe–linear spring [Pa] (0 in compression)."""
        if strain <= 0.0:
            return 0.0
        e_lin = self.modulus_lin_pa
        if not self.has_toe:
            return e_lin * strain
        if strain <= self.toe_strain:
            b = self.toe_exponent
            return e_lin * self.toe_modulus_ratio / b * math.expm1(b * strain)
        return self.toe_end_stress_pa + e_lin * (strain - self.toe_strain)

    def elastic_strain(self, stress_pa: float) -> float:
        """ε_e with σ_e(ε_e) = stress_pa: the inverse of `elastic_stress_pa` (0 for no stress)."""
        if stress_pa <= 0.0:
            return 0.0
        e_lin = self.modulus_lin_pa
        if not self.has_toe:
            return stress_pa / e_lin
        sig_star = self.toe_end_stress_pa
        if stress_pa <= sig_star:
            b = self.toe_exponent
            return math.log1p(stress_pa * b / (e_lin * self.toe_modulus_ratio)) / b
        return self.toe_strain + (stress_pa - sig_star) / e_lin

    def stiffness_n_per_m(self, modulus_pa: float) -> float:
        """Axial stiffness E·A/L0 [N/m] for a tangent modulus [Pa]."""
        return modulus_pa * self.area_m2 / self.length_m

    def prony_compliances_per_pa(self) -> tuple[float, ...]:
        """J_i [1/Pa] of the Kelvin–Voigt units."""
        return tuple(j / self.modulus_lin_pa for j in self.prony_compliance_ratio)

    def linear_viscoelastic(self) -> RealisticFibrilParams:
        """The same fibril without toe, slip and rupture: a linear spring, Prony units and flow in series."""
        return self.model_copy(update={
            "toe_strain": 0.0, "yield_stress_pa": None, "failure_stress_pa": None, "failure_strain": None,
        })

    def with_error(self, model_error: float) -> RealisticFibrilParams:
        """Moduli and viscosities × (1 + model_error) (the fibril stiffer than a nominal); stresses unchanged."""
        if model_error == 0.0:
            return self
        g = 1.0 + model_error
        return self.model_copy(update={
            "modulus_lin_pa": self.modulus_lin_pa * g,
            "flow_viscosity_pa_s": None if self.flow_viscosity_pa_s is None else self.flow_viscosity_pa_s * g,
            "slip_viscosity_pa_s": self.slip_viscosity_pa_s * g,
        })


def piezo_matrices(piezo: PiezoParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the closed-loop piezo q'' = ωn² (v − q) − 2 ζ ωn q', state [q, q']."""
    wn = piezo.natural_frequency_rad_s()
    a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * piezo.damping * wn]])
    b = np.array([0.0, wn * wn])
    return a, b


class FibrilPlant:
    """True state of the rig with a realistic fibril, advanced one period per call with the command held."""

    def __init__(
        self,
        piezo: PiezoParams,
        fibril: RealisticFibrilParams,
        kc_n_per_m: float,
        period_s: float,
        slack_position_m: float,
    ) -> None:
        self.fibril = fibril
        self.kc = kc_n_per_m
        self.s0 = slack_position_m
        self.period_s = period_s
        phi, gamma = discretise(*piezo_matrices(piezo), period_s)
        self._p = (float(phi[0, 0]), float(phi[0, 1]), float(gamma[0]),
                   float(phi[1, 0]), float(phi[1, 1]), float(gamma[1]))
        t = period_s
        self.area_m2 = fibril.area_m2
        self.length_m = fibril.length_m
        # Per KV unit: ε_i' = a ε_i + J (c − a) σ0 + J (1 − c) σ1, exact for σ linear over the period.
        coeffs = []
        beta = 0.0
        for tau, j in zip(fibril.prony_tau_s, fibril.prony_compliances_per_pa()):
            h = t / tau
            a = math.exp(-h)
            c = -math.expm1(-h) / h
            coeffs.append((a, j * (c - a), j * (1.0 - c)))
            beta += j * (1.0 - c)
        self._kv = tuple(coeffs)
        self._h_m = 0.0 if fibril.flow_viscosity_pa_s is None else t / (2.0 * fibril.flow_viscosity_pa_s)
        self._h_p = t / (2.0 * fibril.slip_viscosity_pa_s)
        self._sig_y = math.inf if fibril.yield_stress_pa is None else fibril.yield_stress_pa
        self._sig_f = math.inf if fibril.failure_stress_pa is None else fibril.failure_stress_pa
        self._eps_f = math.inf if fibril.failure_strain is None else fibril.failure_strain
        self._c_tick = self.area_m2 / kc_n_per_m + self.length_m * (beta + self._h_m)
        self._c_rest = self.area_m2 / kc_n_per_m
        # Spring constants as floats.
        self._e_lin = fibril.modulus_lin_pa
        self._toe = fibril.has_toe
        self._b = fibril.toe_exponent
        self._a_t = fibril.modulus_lin_pa * fibril.toe_modulus_ratio / self._b if self._toe else 0.0
        self._eps_star = fibril.toe_strain if self._toe else 0.0
        self._sig_star = fibril.toe_end_stress_pa
        self._kv_a = tuple(a for a, _, _ in coeffs)
        self._kv_d = tuple(d for _, d, _ in coeffs)
        self._kv_b = tuple(b for _, _, b in coeffs)
        self._inv_l0 = 1.0 / self.length_m
        self._a_over_kc = self.area_m2 / kc_n_per_m
        # Linear branch below yield: ε_e = (r − k1)·k2, valid for ε* < ε_e ≤ x_max.
        c = self._c_tick / self.length_m
        self._fast_k1 = c * (self._sig_star - self._e_lin * self._eps_star)
        self._fast_k2 = 1.0 / (1.0 + c * self._e_lin)
        self._fast_x_max = self._eps_star + (self._sig_y - self._sig_star) / self._e_lin
        self.reset(slack_position_m)

    # -- state --------------------------------------------------------------------------------
    def reset(self, x_p_m: float) -> None:
        """A virgin fibril loaded instantly (no creep yet) with the piezo at rest at x_p_m."""
        self.q = x_p_m - self.s0
        self.qd = 0.0
        self.eps_kv = [0.0] * len(self._kv)
        self.eps_flow = 0.0
        self.eps_plastic = 0.0
        self.eps_e = 0.0
        self.time_s = 0.0
        self.ruptured = False
        self.rupture_force_n: float | None = None
        self.rupture_strain: float | None = None
        self.rupture_time_s: float | None = None
        self.slack = self.q <= 0.0
        self.sigma = 0.0
        if not self.slack:
            self.eps_e = self._solve(self.q / self.length_m, self._c_rest, 0.0, 0.0)
            self.sigma = self._stress(self.eps_e)

    def rest_position_m(self, force_n: float) -> float:
        """Piezo position at which a virgin fibril (no creep yet) is at rest holding `force_n` [m]."""
        f = self.fibril
        return self.s0 + f.length_m * f.elastic_strain(force_n / f.area_m2) + force_n / self.kc

    @property
    def x_p_m(self) -> float:
        """True piezo position [m]."""
        return self.q + self.s0

    @property
    def force_n(self) -> float:
        """True cantilever force [N] (= fibril force; 0 when slack or ruptured)."""
        return self.sigma * self.area_m2

    @property
    def stress_pa(self) -> float:
        """True fibril stress σ = F/A [Pa]."""
        return self.sigma

    @property
    def elongation_m(self) -> float:
        """True fibril elongation ΔL = z − F/K_c [m] (the slack position is zero elongation)."""
        return self.q - self.force_n / self.kc

    @property
    def strain(self) -> float:
        """True engineering strain ΔL/L0."""
        return self.elongation_m / self.length_m

    @property
    def rest_strain(self) -> float:
        """Strain of the unloaded fibril now (KV + flow + slip), below which it is slack."""
        return sum(self.eps_kv) + self.eps_flow + self.eps_plastic

    # -- physics ------------------------------------------------------------------------------
    def _stress(self, eps: float) -> float:
        if eps <= 0.0:
            return 0.0
        if eps <= self._eps_star:
            return self._a_t * math.expm1(self._b * eps)
        return self._sig_star + self._e_lin * (eps - self._eps_star)

    def _solve(self, r_strain: float, c: float, hp: float, sig_y: float) -> float:
        """ε_e in [0, r] with ε_e + (c σ(ε_e) + hp max(0, σ − σ_y))/L0 = r (all terms monotone)."""
        inv_l0 = 1.0 / self.length_m
        c = c * inv_l0
        hp = hp * inv_l0
        eps_star, a_t, b, e_lin, sig_star = self._eps_star, self._a_t, self._b, self._e_lin, self._sig_star
        lo, hi = 0.0, r_strain
        x = self.eps_e
        if not lo < x < hi:
            x = 0.5 * hi
        for _ in range(_MAX_ITER):
            if x <= eps_star:
                ex = math.exp(b * x)
                s = a_t * (ex - 1.0)
                ds = a_t * b * ex
                lin = False
            else:
                s = sig_star + e_lin * (x - eps_star)
                ds = e_lin
                lin = True
            slip = s > sig_y
            if slip:
                g = x + c * s + hp * (s - sig_y) - r_strain
                dg = 1.0 + (c + hp) * ds
            else:
                g = x + c * s - r_strain
                dg = 1.0 + c * ds
            if g > 0.0:
                hi = x
            else:
                lo = x
            xn = x - g / dg
            if lin and xn > eps_star:
                # g is affine on this branch: the step is exact unless it crosses the yield kink.
                sn = sig_star + e_lin * (xn - eps_star)
                if (sn > sig_y) == slip:
                    return xn
            if not lo <= xn <= hi:
                xn = 0.5 * (lo + hi)
            if abs(xn - x) <= 1e-15 + 1e-14 * x:
                return xn
            x = xn
        return x

    def advance(self, command_m: float) -> None:
        """One period with the piezo command held at command_m."""
        p00, p01, g0, p10, p11, g1 = self._p
        v = command_m - self.s0
        q0, qd0 = self.q, self.qd
        q = p00 * q0 + p01 * qd0 + g0 * v
        self.qd = p10 * q0 + p11 * qd0 + g1 * v
        self.q = q
        self.time_s += self.period_s
        if self.ruptured:
            return
        sig0 = self.sigma
        sig_y = self._sig_y
        h_m, h_p = self._h_m, self._h_p
        # Viscous strains at the end of the period if σ1 were 0 (the σ1 terms are added after the solve).
        kv_hist = [a * e + d * sig0 for a, d, e in zip(self._kv_a, self._kv_d, self.eps_kv)]
        flow_hist = self.eps_flow + h_m * sig0
        slip_hist = self.eps_plastic
        if sig0 > sig_y:
            slip_hist += h_p * (sig0 - sig_y)
        r = q * self._inv_l0 - sum(kv_hist) - flow_hist - slip_hist
        if r <= 0.0:
            self.slack = True
            eps_e = sig1 = 0.0
        else:
            self.slack = False
            # Fast path: on the linear branch below yield the equation is affine in ε_e.
            eps_e = (r - self._fast_k1) * self._fast_k2
            if self._eps_star < eps_e <= self._fast_x_max:
                sig1 = self._sig_star + self._e_lin * (eps_e - self._eps_star)
            else:
                eps_e = self._solve(r, self._c_tick, self.length_m * h_p, sig_y)
                sig1 = self._stress(eps_e)
        self.eps_e = eps_e
        self.eps_kv = [h + b * sig1 for h, b in zip(kv_hist, self._kv_b)]
        self.eps_flow = flow_hist + h_m * sig1
        if sig1 > sig_y:
            slip_hist += h_p * (sig1 - sig_y)
        self.eps_plastic = slip_hist
        self.sigma = sig1
        if sig1 > self._sig_f or (q - sig1 * self._a_over_kc) * self._inv_l0 > self._eps_f:
            self.ruptured = True
            self.rupture_force_n = sig1 * self.area_m2
            self.rupture_strain = (q - sig1 * self._a_over_kc) * self._inv_l0
            self.rupture_time_s = self.time_s
            self.sigma = 0.0
