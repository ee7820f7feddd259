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
