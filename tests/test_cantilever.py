"""K_c from the thermal tune, Sader's method and a reference lever, checked against independent computations:
the beam's mode shape for χ, numerical integration of the oscillator peak, scipy's Bessel functions and a
lever built from beam theory for Sader, the series-spring geometry for the reference lever."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, optimize, special

from hardware.cantilever import (
    BOLTZMANN_J_PER_K,
    CHI_DISPLACEMENT_FIRST_MODE,
    CHI_OPTICAL_LEVER_FIRST_MODE,
    bessel_k01_ratio,
    hydrodynamic_function_rect,
    load_position_factor,
    reference_cantilever_kc,
    sader_kc,
    sader_reynolds,
    sho_mean_square_m2,
    thermal_tune_kc,
)


def test_chi_constants_follow_from_the_first_mode_shape() -> None:
    lam = optimize.brentq(lambda x: 1 + math.cos(x) * math.cosh(x), 1.0, 3.0)
    sig = (math.cosh(lam) + math.cos(lam)) / (math.sinh(lam) + math.sin(lam))

    def phi(x: float) -> float:
        return math.cosh(lam * x) - math.cos(lam * x) - sig * (math.sinh(lam * x) - math.sin(lam * x))

    def dphi(x: float) -> float:
        return lam * (math.sinh(lam * x) + math.sin(lam * x) - sig * (math.cosh(lam * x) - math.cos(lam * x)))

    # Mode 1 holds 12/λ⁴ of the tip's thermal mean square kT/K (the modes' sum).
    displacement = 12.0 / lam**4
    # An optical lever reads the tip slope; scaled with the static end-load slope 3z/(2L) it sees a virtual
    # deflection (2/3)·φ'(1)/φ(1) times the true one.
    virtual = (2.0 / 3.0) * dphi(1.0) / phi(1.0)
    assert CHI_DISPLACEMENT_FIRST_MODE == pytest.approx(displacement, abs=5e-5)
    assert CHI_OPTICAL_LEVER_FIRST_MODE == pytest.approx(displacement * virtual**2, abs=5e-5)


def test_thermal_tune_is_equipartition_with_quadrature_uncertainty() -> None:
    T, ms, chi = 298.15, 8.2e-23, 0.8174
    est = thermal_tune_kc(T, ms, chi, temperature_uncertainty_k=1.5, mean_square_uncertainty_m2=0.05 * ms,
                          chi_uncertainty=0.01)
    expected = 0.8174 * 1.380649e-23 * 298.15 / 8.2e-23  # written out: χ k_B T / <z²>
    assert est.kc_n_per_m == pytest.approx(expected, rel=1e-12)
    assert est.relative_uncertainty == pytest.approx(math.sqrt((1.5 / 298.15) ** 2 + 0.05**2 + (0.01 / 0.8174) ** 2), rel=1e-12)
    with pytest.raises(ValueError, match="positive"):
        thermal_tune_kc(T, 0.0, chi)


def test_sho_peak_area_matches_numerical_integration() -> None:
    p_dc, f0, q = 3e-27, 2.1e4, 35.0

    def psd(f: float) -> float:
        return p_dc * f0**4 / ((f * f - f0 * f0) ** 2 + (f * f0 / q) ** 2)

    parts = [integrate.quad(psd, a, b, limit=400)[0] for a, b in ((0, 0.9 * f0), (0.9 * f0, 1.1 * f0), (1.1 * f0, 50 * f0))]
    tail = integrate.quad(psd, 50 * f0, np.inf)[0]
    assert sho_mean_square_m2(p_dc, f0, q) == pytest.approx(sum(parts) + tail, rel=1e-6)
    # A thermal peak made for a known K: P_DC = 2 k_B T /(π f0 Q K) gives K back (χ = 1).
    k, t = 4.2, 300.0
    assert thermal_tune_kc(t, sho_mean_square_m2(2 * BOLTZMANN_J_PER_K * t / (math.pi * f0 * q * k), f0, q), 1.0).kc_n_per_m == pytest.approx(k)


@pytest.mark.parametrize("re", [1e-6, 1e-3, 0.3, 1.0, 7.0, 150.0, 1e4])
def test_bessel_ratio_and_hydrodynamic_function_match_scipy(re: float) -> None:
    z = -1j * np.sqrt(1j * re)
    assert bessel_k01_ratio(z) == pytest.approx(complex(special.kv(1, z) / special.kv(0, z)), rel=1e-12)
    # Γ_circ from scipy, Ω written out from Sader's fit at τ = log10 Re.
    s = np.sqrt(1j * re)
    gamma_circ = 1 + 4j * special.kv(1, -1j * s) / (s * special.kv(0, -1j * s))
    t = math.log10(re)
    om_r = np.polyval([0.00069085, -0.0035117, 0.044055, -0.12886, 0.46842, -0.48274, 0.91324], t) / np.polyval(
        [0.00069085, -0.0035862, 0.045155, -0.13444, 0.48690, -0.56964, 1.0], t)
    om_i = np.polyval([-0.000044510, 0.000064577, -0.00010961, 0.016294, -0.029256, -0.024134], t) / np.polyval(
        [0.0028361, -0.014369, 0.079156, -0.18357, 0.55182, -0.59702, 1.0], t)
    assert hydrodynamic_function_rect(re) == pytest.approx(complex((om_r + 1j * om_i) * gamma_circ), rel=1e-10)


def test_hydrodynamic_function_of_a_cylinder_tends_to_its_boundary_layer_limit() -> None:
    # For large Re, K1/K0 → 1 + 1/(2z), so Im Γ_circ → 2√2/√Re (Ω → 1 there only slowly: check Γ_circ alone).
    re = 1e4
    s = np.sqrt(1j * re)
    gamma_circ = 1 + 4j * bessel_k01_ratio(-1j * s) / s
    assert gamma_circ.imag == pytest.approx(2 * math.sqrt(2) / math.sqrt(re), rel=0.01)


def test_sader_gives_back_the_stiffness_of_a_lever_built_from_beam_theory() -> None:
    """A silicon lever of known E, h, b, L; its resonance and Q in air predicted from the same fluid model
    (Sader 1998: ω_f = ω_vac (1 + πρbΓ_r/(4ρ_c h))^-1/2, Q = (4ρ_c h/(πρb) + Γ_r)/Γ_i); Sader's formula must
    return E b h³/(4 L³)."""
    E, rho_c, h, b, L = 169e9, 2330.0, 2.0e-6, 30e-6, 200e-6
    rho, eta = 1.18, 1.86e-5
    k_beam = E * b * h**3 / (4 * L**3)
    lam = 1.8751040687
    w_vac = lam**2 / L**2 * math.sqrt(E * b * h**3 / 12 / (rho_c * b * h))
    w = w_vac
    for _ in range(100):  # fixed point for the resonance in air
        g = hydrodynamic_function_rect(sader_reynolds(rho, eta, w / (2 * math.pi), b))
        w = w_vac / math.sqrt(1 + math.pi * rho * b * g.real / (4 * rho_c * h))
    g = hydrodynamic_function_rect(sader_reynolds(rho, eta, w / (2 * math.pi), b))
    q = (4 * rho_c * h / (math.pi * rho * b) + g.real) / g.imag
    est = sader_kc(L, b, w / (2 * math.pi), q, rho, eta)
    # Sader's Reynolds number is built on the angular frequency: Re = ρ ω b² / (4 η).
    assert sader_reynolds(rho, eta, 1e4, b) == pytest.approx(rho * 2 * math.pi * 1e4 * b**2 / (4 * eta), rel=1e-12)
    # 0.1906 is 3π/(4λ₁⁴) = 0.190594 rounded: the two agree to that rounding (3e-5).
    assert est.kc_n_per_m == pytest.approx(k_beam, rel=1e-4)


def test_sader_uncertainty_uses_each_inputs_sensitivity() -> None:
    args = (200e-6, 30e-6, 6.0e4, 120.0, 1.18, 1.86e-5)
    base = sader_kc(*args).kc_n_per_m
    # L and Q enter linearly: 1 % each → √2 %.
    est = sader_kc(*args, length_uncertainty_m=2e-6, quality_factor_uncertainty=1.2)
    assert est.relative_uncertainty == pytest.approx(math.sqrt(2) * 0.01, rel=1e-3)
    # The width's sensitivity, from finite differences here with a different step.
    kp = sader_kc(args[0], args[1] * 1.001, *args[2:]).kc_n_per_m
    km = sader_kc(args[0], args[1] * 0.999, *args[2:]).kc_n_per_m
    sens = (math.log(kp) - math.log(km)) / (math.log(1.001) - math.log(0.999))
    assert 0.0 < sens < 2.0  # b² times Γ_i, which falls with Re ∝ b² (as Re^-0.5 … Re^-1)
    assert sader_kc(*args, width_uncertainty_m=0.3e-6).relative_uncertainty == pytest.approx(sens * 0.01, rel=1e-3)
    assert base > 0
    with pytest.raises(ValueError, match="outside"):
        hydrodynamic_function_rect(2e4)


def test_reference_cantilever_matches_the_series_springs_it_models() -> None:
    """Simulate the two slopes from springs in series and tilt, then recover K_c."""
    k_ref, k_c, invols, theta = 2.0, 3.1, 50e-9, math.radians(11.0)
    # On the rigid surface the lever bends by z / cos θ; on the reference the normal force N satisfies
    # z = N/K_ref + N cos²θ/K_c and the lever bends N cos θ / K_c. Sensor volts = bend / InvOLS.
    s_hard = 1 / (math.cos(theta) * invols)
    n_per_z = 1 / (1 / k_ref + math.cos(theta) ** 2 / k_c)
    s_ref = n_per_z * math.cos(theta) / k_c / invols
    est = reference_cantilever_kc(k_ref, s_hard, s_ref, tilt_deg=11.0, reference_kc_uncertainty_n_per_m=0.04,
                                  slope_hard_uncertainty_v_per_m=0.01 * s_hard, slope_on_reference_uncertainty_v_per_m=0.01 * s_ref)
    assert est.kc_n_per_m == pytest.approx(k_c, rel=1e-12)
    r = s_hard / s_ref
    assert est.relative_uncertainty == pytest.approx(math.hypot(0.02, r * math.sqrt(2) * 0.01 / (r - 1)), rel=1e-9)
    with pytest.raises(ValueError, match="must be smaller than on the rigid surface"):
        reference_cantilever_kc(k_ref, s_ref, s_hard)
    with pytest.raises(ValueError, match="same sign"):
        reference_cantilever_kc(k_ref, s_hard, -s_ref)


def test_load_position_factor_is_the_end_loaded_beam() -> None:
    # Beam deflection under a load at a from the clamp: F a³/(3EI); stiffness ratio (L/a)³.
    assert load_position_factor(200e-6, 0.0) == 1.0
    assert load_position_factor(200e-6, 20e-6) == pytest.approx((200 / 180) ** 3)
    with pytest.raises(ValueError, match="must lie in"):
        load_position_factor(200e-6, 200e-6)
