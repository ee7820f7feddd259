"""Cantilever spring constant K_c from the three lab methods, and the load-position correction (pure, SI units).

Each method returns a `KcEstimate` (value and standard uncertainty, first-order propagation):

* thermal tune (equipartition): K_c = χ · k_B · T / ⟨z²⟩, `thermal_tune_kc`;
* Sader's method for a rectangular lever in a fluid: K_c = 0.1906 ρ b² L Q Γ_i(Re) ω², `sader_kc`;
* a reference cantilever of known stiffness: K_c = K_ref · cos²θ · (S_hard/S_ref − 1), `reference_cantilever_kc`.

The formulas, their assumptions and the uncertainty budget are written out in docs/calibration.md.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

BOLTZMANN_J_PER_K = 1.380649e-23  # exact in the SI since 2019

# χ of the thermal tune for the first flexural mode of a rectangular lever (Euler–Bernoulli beam, end-loaded
# static calibration of the deflection sensitivity). Measured with a sensor of the tip's displacement
# (interferometer, capacitive), the first mode holds 12/λ₁⁴ = 0.9707 of the thermal energy of all modes;
# measured with an optical lever (which reads the slope at the tip, scaled by a static, end-loaded InvOLS)
# its apparent amplitude is also 0.9177× the true one, so χ = 0.9707 · 0.9177² = 0.8174. λ₁ = 1.8751 is the
# first root of 1 + cos λ cosh λ = 0. tests/test_cantilever.py derives both numbers from the mode shape.
CHI_DISPLACEMENT_FIRST_MODE = 0.9707
CHI_OPTICAL_LEVER_FIRST_MODE = 0.8174

# Sader's rational fits of the correction Ω(τ) = Γ_rect/Γ_circ, τ = log10(Re) (J. E. Sader, J. Appl. Phys. 84,
# 64 (1998); used for the calibration in Sader, Chon, Mulvaney, Rev. Sci. Instrum. 70, 3967 (1999)).
# Sader states them accurate for 10⁻⁶ ≤ Re ≤ 10⁴; outside that range the method is refused here.
_OMEGA_R_NUM = (0.91324, -0.48274, 0.46842, -0.12886, 0.044055, -0.0035117, 0.00069085)
_OMEGA_R_DEN = (1.0, -0.56964, 0.48690, -0.13444, 0.045155, -0.0035862, 0.00069085)
_OMEGA_I_NUM = (-0.024134, -0.029256, 0.016294, -0.00010961, 0.000064577, -0.000044510)
_OMEGA_I_DEN = (1.0, -0.59702, 0.55182, -0.18357, 0.079156, -0.014369, 0.0028361)
SADER_RE_RANGE = (1e-6, 1e4)
SADER_PREFACTOR = 0.1906


class KcEstimate(NamedTuple):
    """A spring constant [N/m] and its standard uncertainty [N/m]."""

    kc_n_per_m: float
    uncertainty_n_per_m: float

    @property
    def relative_uncertainty(self) -> float:
        return self.uncertainty_n_per_m / self.kc_n_per_m


def _rel(u: float, x: float) -> float:
    return u / abs(x) if x else 0.0


def _quadrature(*terms: float) -> float:
    return math.sqrt(sum(t * t for t in terms))


# -- thermal tune -------------------------------------------------------------------------------------------
def sho_mean_square_m2(psd_dc_m2_per_hz: float, resonance_hz: float, quality_factor: float) -> float:
    """⟨z²⟩ [m²] under a fitted simple-harmonic-oscillator peak.

    The one-sided PSD model P(f) = P_DC · f₀⁴ / ((f² − f₀²)² + (f·f₀/Q)²) (white floor excluded) integrates
    over 0 … ∞ to ⟨z²⟩ = π · f₀ · Q · P_DC / 2.
    """
    return math.pi * resonance_hz * quality_factor * psd_dc_m2_per_hz / 2.0


def thermal_tune_kc(temperature_k: float, mean_square_m2: float, chi: float, *,
                    temperature_uncertainty_k: float = 0.0, mean_square_uncertainty_m2: float = 0.0,
                    chi_uncertainty: float = 0.0) -> KcEstimate:
    """K_c = χ · k_B · T / ⟨z²⟩ ± u.

    ⟨z²⟩ is the mean-square deflection of the first flexural mode (the area under its peak in the thermal PSD,
    in m², i.e. already converted from V² with an InvOLS); χ corrects for the energy in the other modes and,
    for an optical lever, for reading slope instead of displacement (`CHI_*`). Relative uncertainties add in
    quadrature (K_c is a product of powers ±1 of T, ⟨z²⟩ and χ).
    """
    if not (temperature_k > 0 and mean_square_m2 > 0 and chi > 0):
        raise ValueError("thermal tune needs a positive temperature, mean-square deflection and correction factor")
    kc = chi * BOLTZMANN_J_PER_K * temperature_k / mean_square_m2
    rel = _quadrature(_rel(temperature_uncertainty_k, temperature_k), _rel(mean_square_uncertainty_m2, mean_square_m2),
                      _rel(chi_uncertainty, chi))
    return KcEstimate(kc, kc * rel)


# -- Sader --------------------------------------------------------------------------------------------------
def _poly(coeffs: tuple[float, ...], x: float) -> float:
    return sum(c * x**i for i, c in enumerate(coeffs))


def bessel_k01_ratio(z: complex) -> complex:
    """K₁(z)/K₀(z) for complex z with Re z > 0, from K_ν(z) = ∫₀^∞ exp(−z cosh t) cosh(νt) dt.

    Both integrals are taken with the factor e^z pulled out (it cancels in the ratio, and keeps large |z| from
    underflowing) by the trapezoidal rule, which converges geometrically for this analytic, doubly-exponentially
    decaying integrand; the step shrinks as 1/√|z| to resolve the peak at t = 0, and the range ends where the
    integrand has fallen below e⁻⁵⁰.
    """
    if not z.real > 0:
        raise ValueError("the integral form of K_ν needs Re z > 0")
    t_end = math.acosh(1.0 + 50.0 / z.real)
    h = min(0.02, 0.1 / math.sqrt(abs(z)))
    t = np.arange(0.0, t_end + h, h)
    w = np.exp(-z * (np.cosh(t) - 1.0))
    w[0] *= 0.5
    k0 = complex(np.sum(w))
    k1 = complex(np.sum(w * np.cosh(t)))
    return k1 / k0


def sader_reynolds(fluid_density_kg_per_m3: float, fluid_viscosity_pa_s: float, resonance_hz: float,
                   width_m: float) -> float:
    """Re = ρ ω b² / (4 η), ω = 2π f₀ (Sader's Reynolds number of a lever of width b)."""
    return fluid_density_kg_per_m3 * 2.0 * math.pi * resonance_hz * width_m**2 / (4.0 * fluid_viscosity_pa_s)


def hydrodynamic_function_rect(reynolds: float) -> complex:
    """Γ_rect(Re) = Ω(log10 Re) · Γ_circ(Re) of a rectangular beam (Sader 1998).

    Γ_circ = 1 + 4i K₁(−i√(iRe)) / (√(iRe) K₀(−i√(iRe))) is the exact function of a circular cylinder of
    diameter b; Ω is Sader's rational fit of the ratio for a thin rectangular section.
    """
    lo, hi = SADER_RE_RANGE
    if not lo <= reynolds <= hi:
        raise ValueError(f"Reynolds number {reynolds:.3g} is outside {lo:g} … {hi:g}, where Sader's fit of the "
                         "rectangular hydrodynamic function holds")
    s = complex(np.sqrt(1j * reynolds))
    gamma_circ = 1.0 + 4j * bessel_k01_ratio(-1j * s) / s
    tau = math.log10(reynolds)
    omega = complex(_poly(_OMEGA_R_NUM, tau) / _poly(_OMEGA_R_DEN, tau), _poly(_OMEGA_I_NUM, tau) / _poly(_OMEGA_I_DEN, tau))
    return omega * gamma_circ


def _sader_value(length_m: float, width_m: float, resonance_hz: float, quality_factor: float,
                 density: float, viscosity: float) -> float:
    gamma_i = hydrodynamic_function_rect(sader_reynolds(density, viscosity, resonance_hz, width_m)).imag
    omega = 2.0 * math.pi * resonance_hz
    return SADER_PREFACTOR * density * width_m**2 * length_m * quality_factor * gamma_i * omega**2


def sader_kc(length_m: float, width_m: float, resonance_hz: float, quality_factor: float,
             fluid_density_kg_per_m3: float, fluid_viscosity_pa_s: float, *,
             length_uncertainty_m: float = 0.0, width_uncertainty_m: float = 0.0, resonance_uncertainty_hz: float = 0.0,
             quality_factor_uncertainty: float = 0.0, density_uncertainty_kg_per_m3: float = 0.0,
             viscosity_uncertainty_pa_s: float = 0.0) -> KcEstimate:
    """K_c = 0.1906 ρ b² L Q Γ_i(Re) ω² ± u (Sader, Chon, Mulvaney 1999) for a rectangular lever.

    L and b are the plan-view length and width, f₀ and Q the fundamental resonance and its quality factor
    measured in the fluid of density ρ and viscosity η (usually air). The uncertainty propagates each input's
    relative uncertainty with its sensitivity ∂ln K/∂ln x (taken numerically: Γ_i depends on ρ, η, f₀, b).
    """
    args = [length_m, width_m, resonance_hz, quality_factor, fluid_density_kg_per_m3, fluid_viscosity_pa_s]
    if not all(a > 0 for a in args):
        raise ValueError("Sader's method needs a positive length, width, resonance, quality factor, density and viscosity")
    us = [length_uncertainty_m, width_uncertainty_m, resonance_uncertainty_hz, quality_factor_uncertainty,
          density_uncertainty_kg_per_m3, viscosity_uncertainty_pa_s]
    kc = _sader_value(*args)
    terms = []
    step = 1e-4
    for i, (x, u) in enumerate(zip(args, us)):
        if u == 0.0:
            continue
        up, dn = list(args), list(args)
        up[i], dn[i] = x * (1 + step), x * (1 - step)
        sensitivity = (math.log(_sader_value(*up)) - math.log(_sader_value(*dn))) / (math.log1p(step) - math.log1p(-step))
        terms.append(sensitivity * u / x)
    return KcEstimate(kc, kc * _quadrature(*terms))


# -- reference cantilever ----------------------------------------------------------------------------------
def load_position_factor(length_m: float, offset_m: float) -> float:
    """(L / (L − ΔL))³: the stiffness at ΔL from the free end of a lever of length L over its end-loaded one.

    An Euler–Bernoulli cantilever loaded at distance a from its clamp has stiffness 3EI/a³; a = L − ΔL.
    """
    if not 0.0 <= offset_m < length_m:
        raise ValueError(f"load offset {offset_m:g} m must lie in 0 … the lever length {length_m:g} m")
    return (length_m / (length_m - offset_m)) ** 3


def reference_cantilever_kc(reference_kc_n_per_m: float, slope_hard_v_per_m: float, slope_on_reference_v_per_m: float,
                            *, tilt_deg: float = 0.0, reference_kc_uncertainty_n_per_m: float = 0.0,
                            slope_hard_uncertainty_v_per_m: float = 0.0,
                            slope_on_reference_uncertainty_v_per_m: float = 0.0,
                            tilt_uncertainty_deg: float = 0.0) -> KcEstimate:
    """K_c = K_ref · cos²θ · (S_hard/S_ref − 1) ± u.

    S_hard and S_ref are the deflection signal per piezo displacement [V/m] pressing the lever on a rigid
    surface and on the reference lever (of stiffness K_ref at the contact point: apply `load_position_factor`
    to a reference not touched at its end). θ is the lever's tilt to the reference. Derivation (docs/
    calibration.md): with the force N normal to the reference, the lever bends by N cos θ / K_c, the piezo
    travel is z = N / K_ref + N cos²θ / K_c, and on the rigid surface z = (lever bend)·cos θ; the ratio of the
    two slopes then gives the formula. u: K_ref and the slope ratio r = S_hard/S_ref (relative uncertainties
    in quadrature) and θ; the ratio term is amplified by r/(r − 1), so a reference much stiffer than the
    lever (r → 1) gives a poor K_c.
    """
    if not reference_kc_n_per_m > 0:
        raise ValueError("the reference stiffness must be positive")
    if slope_hard_v_per_m == 0.0 or slope_on_reference_v_per_m == 0.0 or (slope_hard_v_per_m > 0) != (slope_on_reference_v_per_m > 0):
        raise ValueError("the two slopes must be non-zero and of the same sign")
    r = slope_hard_v_per_m / slope_on_reference_v_per_m
    if not r > 1.0:
        raise ValueError(f"the slope on the reference ({slope_on_reference_v_per_m:.6g} V/m) must be smaller than on the "
                         f"rigid surface ({slope_hard_v_per_m:.6g} V/m): the reference lever gives way")
    if not 0.0 <= tilt_deg < 45.0:
        raise ValueError("tilt must be 0 … 45 degrees")
    theta = math.radians(tilt_deg)
    c2 = math.cos(theta) ** 2
    kc = reference_kc_n_per_m * c2 * (r - 1.0)
    u_r = r * _quadrature(_rel(slope_hard_uncertainty_v_per_m, slope_hard_v_per_m),
                          _rel(slope_on_reference_uncertainty_v_per_m, slope_on_reference_v_per_m))
    rel = _quadrature(_rel(reference_kc_uncertainty_n_per_m, reference_kc_n_per_m), u_r / (r - 1.0),
                      2.0 * math.tan(theta) * math.radians(tilt_uncertainty_deg))
    return KcEstimate(kc, kc * rel)
