"""Closed forms of the realistic fibril's linear viscoelastic part (the truth the analysis is checked against).

In the linear region of the spring (ε_e > ε*, or everywhere without a toe) and below yield, the
fibril is a spring E_lin, the Prony Kelvin–Voigt units (J_i, τ_i) and the flow dashpot η_M in
series, so its compliances add:

    J*(ω) = 1/E_lin + Σ_i J_i/(1 + iωτ_i) + 1/(iωη_M),    E*(ω) = 1/J*(ω) = E′ + iE″
    J(t)  = 1/E_lin + Σ_i J_i (1 − e^{−t/τ_i}) + t/η_M     (creep compliance, stress step at t = 0)

σ̂ = E* ε̂ with the strain lagging the stress, so E″ ≥ 0.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .fibril_plant import RealisticFibrilParams


def complex_compliance_per_pa(params: RealisticFibrilParams, frequency_hz: float) -> complex:
    """J*(ω) = J′ − iJ″ [1/Pa] at frequency_hz > 0."""
    w = 2.0 * math.pi * frequency_hz
    j = complex(1.0 / params.modulus_lin_pa)
    for tau, ji in zip(params.prony_tau_s, params.prony_compliances_per_pa()):
        j += ji / (1.0 + 1j * w * tau)
    if params.flow_viscosity_pa_s is not None:
        j += 1.0 / (1j * w * params.flow_viscosity_pa_s)
    return j


def complex_modulus_pa(params: RealisticFibrilParams, frequency_hz: float) -> complex:
    """E*(ω) = E′ + iE″ [Pa] at frequency_hz > 0."""
    return 1.0 / complex_compliance_per_pa(params, frequency_hz)


def storage_loss_moduli_pa(params: RealisticFibrilParams, frequency_hz: float) -> tuple[float, float]:
    """(E′, E″) [Pa] at frequency_hz."""
    e = complex_modulus_pa(params, frequency_hz)
    return e.real, e.imag


def creep_compliance_per_pa(params: RealisticFibrilParams, t_s: ArrayLike) -> NDArray[np.float64]:
    """J(t) [1/Pa] for a stress step at t = 0 (t_s ≥ 0)."""
    t = np.asarray(t_s, dtype=float)
    j = np.full_like(t, 1.0 / params.modulus_lin_pa)
    for tau, ji in zip(params.prony_tau_s, params.prony_compliances_per_pa()):
        j = j - ji * np.expm1(-t / tau)
    if params.flow_viscosity_pa_s is not None:
        j = j + t / params.flow_viscosity_pa_s
    return j


def recovery_strain(params: RealisticFibrilParams, stress_pa: float, hold_s: float, t_s: ArrayLike) -> NDArray[np.float64]:
    """Strain at t_s ≥ hold_s after a stress step stress_pa at 0 removed at hold_s (Boltzmann superposition)."""
    t = np.asarray(t_s, dtype=float)
    return stress_pa * (creep_compliance_per_pa(params, t) - creep_compliance_per_pa(params, t - hold_s))


def tangent_modulus_pa(params: RealisticFibrilParams, elastic_strain: float) -> float:
    """dσ/dε_e of the toe–linear spring [Pa] (E_0 at zero strain, E_lin above ε*)."""
    if not params.has_toe or elastic_strain >= params.toe_strain:
        return params.modulus_lin_pa
    e0 = params.modulus_lin_pa * params.toe_modulus_ratio
    return e0 * math.exp(params.toe_exponent * max(elastic_strain, 0.0))


# -- relaxation ------------------------------------------------------------------------------------------------------
#
# The operational compliance of the series model is the Laplace-Carson transform of J(t),
#
#     J̄(s) = s Ĵ(s) = 1/E_lin + Σ_i J_i/(1 + sτ_i) + 1/(sη_M),
#
# and for a linear material the relaxation modulus E(t) and J(t) obey Ē(s) J̄(s) = 1 (s Ê(s) · s Ĵ(s) = 1). So
#
#     Ê(s) = 1/(s J̄(s)),
#
# a rational function whose poles are s = 0 (no flow only: the equilibrium modulus E_∞) and the zeros p_k of J̄.
# J̄ is real on the negative axis and strictly decreasing between its poles −1/τ_i (and 0 with flow), since
# dJ̄/ds = −Σ J_i τ_i/(1 + sτ_i)² − 1/(s²η_M) < 0; it runs from +∞ to −∞ across each interval between
# consecutive poles, and from −∞ (just left of −1/τ_min) to 1/E_lin (s → −∞) beyond the last one, so it has
# exactly one zero in each: n + 1 zeros with flow, n without. Each is found by bisection in its interval, and
# E(t) = E_∞ + Σ_k E_k e^{−t/λ_k},  λ_k = −1/p_k,  E_k = Res_{p_k} Ê = 1/(p_k J̄′(p_k)),
# E_∞ = 1/J̄(0) = 1/(1/E_lin + Σ J_i) without flow (0 with flow). E(0) = E_lin (the spring alone responds at
# once), which the terms satisfy: E_∞ + Σ E_k = E_lin (checked in the tests).


def _operational_compliance(params: RealisticFibrilParams, s: float) -> tuple[float, float]:
    """(J̄(s), dJ̄/ds) [1/Pa, s/Pa] at real s."""
    j = 1.0 / params.modulus_lin_pa
    dj = 0.0
    for tau, ji in zip(params.prony_tau_s, params.prony_compliances_per_pa()):
        den = 1.0 + s * tau
        j += ji / den
        dj -= ji * tau / (den * den)
    if params.flow_viscosity_pa_s is not None:
        j += 1.0 / (s * params.flow_viscosity_pa_s)
        dj -= 1.0 / (s * s * params.flow_viscosity_pa_s)
    return j, dj


def relaxation_spectrum(params: RealisticFibrilParams) -> tuple[float, tuple[tuple[float, float], ...]]:
    """(E_∞ [Pa], ((λ_k [s], E_k [Pa]), ...) by increasing λ): E(t) = E_∞ + Σ_k E_k e^{−t/λ_k} of the linear part."""
    units = sorted((tau, ji) for tau, ji in zip(params.prony_tau_s, params.prony_compliances_per_pa()) if ji > 0)
    poles = [-1.0 / tau for tau, _ in units]  # increasing: −1/τ_min first ... −1/τ_max last
    flow = params.flow_viscosity_pa_s is not None
    # Intervals (lo, hi) of s with one zero each, J̄(lo+) = −∞·(sign) ... J̄ decreasing from +∞ at lo+ to −∞ at hi−.
    edges = poles + ([0.0] if flow else [])
    intervals = [(edges[i], edges[i + 1]) for i in range(len(edges) - 1)]
    if poles:
        lo = poles[0]
        span = 1.0
        while _operational_compliance(params, lo - span)[0] < 0.0:  # J̄ → 1/E_lin > 0 as s → −∞
            span *= 2.0
        intervals.insert(0, (lo - span, lo))
    terms = []
    for a, b in intervals:
        lo_s, hi_s = a, b
        for _ in range(200):  # bisection to machine precision: J̄(lo_s) > 0 > J̄(hi_s) inside the interval
            mid = 0.5 * (lo_s + hi_s)
            if mid in (lo_s, hi_s):
                break
            if _operational_compliance(params, mid)[0] > 0.0:
                lo_s = mid
            else:
                hi_s = mid
        p = 0.5 * (lo_s + hi_s)
        _, dj = _operational_compliance(params, p)
        terms.append((-1.0 / p, 1.0 / (p * dj)))
    e_inf = 0.0 if flow else 1.0 / (1.0 / params.modulus_lin_pa + sum(j for _, j in units))
    return e_inf, tuple(sorted(terms))


def relaxation_modulus_pa(params: RealisticFibrilParams, t_s: ArrayLike) -> NDArray[np.float64]:
    """E(t) [Pa] for a strain step at t = 0 (t_s ≥ 0), in the linear region and below yield."""
    t = np.asarray(t_s, dtype=float)
    e_inf, terms = relaxation_spectrum(params)
    e = np.full_like(t, e_inf)
    for lam, ek in terms:
        e = e + ek * np.exp(-t / lam)
    return e


def relaxation_stress_pa(params: RealisticFibrilParams, strain_t_s: ArrayLike, strain: ArrayLike,
                         t_s: ArrayLike) -> NDArray[np.float64]:
    """σ(t) [Pa] for a strain history given at increasing times (linear between them, a step to its first value at
    its first time, 0 before), by Boltzmann superposition σ(t) = ∫ E(t − s) dε(s), each linear piece in closed form."""
    th = np.asarray(strain_t_s, dtype=float)
    eh = np.asarray(strain, dtype=float)
    t = np.asarray(t_s, dtype=float)
    e_inf, terms = relaxation_spectrum(params)
    out = np.zeros_like(t)
    on = t >= th[0]
    out[on] += eh[0] * (e_inf + sum(ek * np.exp(-(t[on] - th[0]) / lam) for lam, ek in terms))
    for j in range(len(th) - 1):
        a, b = th[j], th[j + 1]
        de = eh[j + 1] - eh[j]
        if de == 0.0 or b <= a:
            continue
        sel = t > a
        if not np.any(sel):
            continue
        ts = t[sel]
        u = np.minimum(ts, b)  # the piece up to t: ∫_a^u E(t − s) ε̇ ds
        rate = de / (b - a)
        add = e_inf * rate * (u - a)
        for lam, ek in terms:
            add = add + ek * rate * lam * (np.exp(-(ts - u) / lam) - np.exp(-(ts - a) / lam))
        out[sel] += add
    return out
