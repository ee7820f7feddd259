"""First-order uncertainty of stress, E (ramp, step), E′, E″ and J (creep) against a Monte Carlo of the same inputs.

The Monte Carlo draws the diameter, K_eff and the InvOLS (or a force sensitivity given as it is) from normal
distributions of the stated relative uncertainties, rebuilds the record a run would have stored with those
true constants (every force scaled by the sensor's error, the analysis given the drawn K_c and diameter) and
runs the analysis itself on each draw: the spread of its figures is the uncertainty, computed without the
propagation's formulas. The records have a cantilever compliance comparable with the fibril's (K_c a few
times the fibril's stiffness), so the deflection terms carry weight and a propagation that left them out
would fail here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from app.analysis import analyze_creep, analyze_dma, analyze_step, analyze_tensile
from app.analysis.dma import SineWindow
from app.analysis.uncertainty import UncertaintyInputs, propagate
from app.runs.analysis import uncertainty_inputs
from controller import creep, ramp, step

D, L0 = 200e-9, 50e-6
AREA = math.pi * D ** 2 / 4
KC = 0.6  # N/m: a 400 MPa fibril of 200 nm × 50 µm is 0.25 N/m
U_D, U_K, U_S = 0.03, 0.04, 0.03
N_DRAWS = 1500


def _x(f: np.ndarray, strain: np.ndarray) -> np.ndarray:
    return 10e-6 + strain * L0 + f / KC


def _monte_carlo(analyse: Callable[[np.ndarray, float, float, float], dict[str, Any]], f: np.ndarray, invols: bool,
                 figures: Callable[[dict[str, Any]], list[float]], n: int = N_DRAWS) -> np.ndarray:
    """Standard deviations of `figures` over draws of the diameter, K_eff and the sensor factor."""
    rng = np.random.default_rng(17)
    out = []
    for _ in range(n):
        e_d, e_k, e_s = rng.normal(0.0, (U_D, U_K, U_S))
        # With an InvOLS the force is K_eff · InvOLS · V; a force sensitivity given as it is scales it alone.
        scale = (1 + e_k) * (1 + e_s) if invols else (1 + e_s)
        # The command is in the sensor's units too: the true force of a step's command is scaled alike.
        out.append(figures(analyse(f * scale, D * (1 + e_d), KC * (1 + e_k), scale)))
    return np.std(np.asarray(out), axis=0, ddof=1)


def _inputs(invols: bool) -> UncertaintyInputs:
    return UncertaintyInputs(diameter_rel=U_D, kc_rel=U_K, sensitivity_rel=U_S, force_from_invols=invols)


def _check(mc: np.ndarray, first_order: list[float], names: list[str]) -> None:
    for name, u_mc, u in zip(names, mc, first_order):
        assert u == pytest.approx(u_mc, rel=0.05), f"{name}: first order {u:.4g}, Monte Carlo {u_mc:.4g}"


@pytest.mark.parametrize("invols", [True, False], ids=["invols", "force-sensitivity"])
def test_ramp_modulus_strength_break_and_toughness(invols: bool) -> None:
    # Linear E to σ_y, then a softer line to the break (a 0.2 % offset yield on it), from a preload σ_p: the toe
    # (where the E line meets σ = 0) lies below the zero reference, by σ_p/E, and moves with the deflection.
    e, e2, sy, sb, sp = 400e6, 100e6, 50e6, 80e6, 5e6
    stress = np.linspace(sp, sb, 4001)
    strain = np.where(stress <= sy, (stress - sp) / e, (sy - sp) / e + (stress - sy) / e2)
    f0 = stress * AREA
    x = _x(f0, strain)
    f0 = np.concatenate([f0, [0.0]])
    x = np.concatenate([x, [x[-1]]])
    t = np.arange(f0.size) * 1e-3
    seq = f0.size - 1

    def analyse(f: np.ndarray, d: float, kc: float, scale: float = 1.0) -> dict[str, Any]:
        return analyze_tensile(t, f, x, ramp(0.0, 1e-6, 3e-6), diameter_m=d, length_m=L0, kc_n_per_m=kc,
                               rupture_seq=seq).as_dict()

    names = ["modulus_pa", "ultimate_stress_pa", "strain_at_break", "toughness_j_per_m3", "yield_stress_pa",
             "yield_strain", "toe_strain"]
    a = analyse(f0, D, KC)
    assert a["yield_stress_pa"] is not None and a["toe_strain"] == pytest.approx(-sp / e, rel=1e-3)
    u = propagate("ramp", a, _inputs(invols), reference_stress_pa=f0[0] / AREA)
    first = [u["modulus_u_pa"], u["ultimate_stress_u_pa"], u["strain_at_break_u"], u["toughness_u_j_per_m3"],
             u["yield_stress_u_pa"], u["yield_strain_u"], u["toe_strain_u"]]
    # The deflection is a good part of the strain here: without its term u(E) would be far from the spread.
    assert u["cantilever_compliance_per_pa"] * e == pytest.approx(AREA * e / (KC * L0))
    _check(_monte_carlo(analyse, f0, invols, lambda r: [r[k] for k in names]), first, names)


@pytest.mark.parametrize("invols", [True, False], ids=["invols", "force-sensitivity"])
def test_step_stress_strain_and_secant_modulus(invols: bool) -> None:
    e, f_pre, df = 300e6, 0.5e-6, 0.5e-6
    t = np.arange(3000) * 1e-3
    f0 = f_pre + df * np.where(t >= 1.0, -np.expm1(-(t - 1.0) / 0.05), 0.0)
    x = _x(f0, f0 / AREA / e)

    def analyse(f: np.ndarray, d: float, kc: float, scale: float = 1.0) -> dict[str, Any]:
        return analyze_step(t, f, x, step(f_pre * scale, df * scale, 1.0, 3.0), diameter_m=d, length_m=L0,
                            kc_n_per_m=kc).as_dict()

    names = ["stress_step_pa", "strain_step", "secant_modulus_pa"]
    u = propagate("step", analyse(f0, D, KC), _inputs(invols))
    first = [u["stress_step_u_pa"], u["strain_step_u"], u["secant_modulus_u_pa"]]
    _check(_monte_carlo(analyse, f0, invols, lambda r: [r[k] for k in names]), first, names)


@pytest.mark.parametrize("invols", [True, False], ids=["invols", "force-sensitivity"])
def test_dma_storage_and_loss_moduli_tan_delta(invols: bool) -> None:
    # A Kelvin–Voigt unit with E″ comparable to E′, so that the deflection mixes them (E′² − E″², 2E′E″).
    e, eta, freq = 300e6, 8e6, 5.0
    w = 2 * np.pi * freq
    t = np.arange(int(round((0.5 + 8 / freq) / 1e-3))) * 1e-3
    windows = [SineWindow(freq, 0.5, 8, 0.0, 0.0)]
    tau = t - 0.5
    strain = 0.01 + 0.004 * np.sin(w * tau)
    stress = e * strain + eta * 0.004 * w * np.cos(w * tau)
    f0 = stress * AREA
    x = _x(f0, strain)

    def analyse(f: np.ndarray, d: float, kc: float, scale: float = 1.0) -> dict[str, Any]:
        return analyze_dma(t, f, x, windows, diameter_m=d, length_m=L0, kc_n_per_m=kc).as_dict()

    names = ["storage_modulus_pa", "loss_modulus_pa", "tan_delta", "modulus_abs_pa", "strain_amplitude",
             "storage_compliance_per_pa"]
    a = analyse(f0, D, KC)
    p = a["points"][0]
    assert p["loss_modulus_pa"] == pytest.approx(w * eta, rel=1e-6)
    u = propagate("dma", a, _inputs(invols))["points"][0]
    first = [u["storage_modulus_u_pa"], u["loss_modulus_u_pa"], u["tan_delta_u"], u["modulus_abs_u_pa"],
             u["strain_amplitude_u"], u["storage_compliance_u_per_pa"]]
    _check(_monte_carlo(analyse, f0, invols, lambda r: [r["points"][0][k] for k in names]), first, names)


def test_creep_compliance_stress_and_sls_moduli() -> None:
    j0, j1, tau_r = 1 / 400e6, 1 / 800e6, 2.0
    hold_n = 0.6e-6
    program = creep(0.1e-6, 0.5, hold_n, 0.01, 20.0)
    t = np.arange(int(round(program.duration_s / 1e-3))) * 1e-3
    f0 = program.values(t)
    t_mid = 0.505
    sigma = (hold_n - 0.1e-6) / AREA
    j = j0 + j1 * -np.expm1(-np.maximum(t - t_mid, 0.0) / tau_r)
    strain = np.where(t >= 0.51, sigma * j, 0.0)
    x = _x(f0, strain)

    def analyse(f: np.ndarray, d: float, kc: float, scale: float = 1.0) -> dict[str, Any]:
        return analyze_creep(t, f, x, program, diameter_m=d, length_m=L0, kc_n_per_m=kc, points_per_decade=8).as_dict()

    a = analyse(f0, D, KC)
    assert a["sls"]["parameters"]["tau_s"] == pytest.approx(tau_r, rel=1e-2)
    u = propagate("creep", a, _inputs(True))
    names = ["stress_pa", "J(1 s)", "J(10 s)", "E1", "E2", "strain_at_hold_end"]

    def figures(r: dict[str, Any]) -> list[float]:
        p = r["sls"]["parameters"]
        return [r["stress_pa"], r["compliance_at"]["1"], r["compliance_at"]["10"], p["e1_pa"], p["e2_pa"],
                r["strain_at_hold_end"]]

    first = [u["stress_u_pa"], u["compliance_u_at"]["1"], u["compliance_u_at"]["10"],
             u["sls_parameters_u"]["e1_pa"], u["sls_parameters_u"]["e2_pa"], u["strain_at_hold_end_u"]]
    _check(_monte_carlo(analyse, f0, True, figures, n=800), first, names)


def test_inputs_come_from_the_sample_and_the_calibration_record() -> None:
    sample = {"diameter_m": 200e-9, "diameter_uncertainty_m": 20e-9}
    cal = {"source": "record", "id": 3, "rig_name": "twin", "calibrated_on": "2026-12-01", "kc_n_per_m": 5.0,
           "kc_uncertainty_n_per_m": 0.5, "kc_method": "thermal tune", "force_sensitivity_n_per_v": 1e-6,
           "force_sensitivity_uncertainty_n_per_v": 0.03e-6, "kc_effective_n_per_m": 5.0}
    inp = uncertainty_inputs(sample, cal)
    assert inp.stated == ("diameter", "kc", "force_sensitivity")
    assert inp.diameter_rel == pytest.approx(0.1) and inp.kc_rel == pytest.approx(0.1)
    assert not inp.force_from_invols and inp.sensitivity_rel == pytest.approx(0.03)
    assert inp.force_rel == pytest.approx(0.03)  # F = C·V: K_c reaches force only through the deflection
    with_invols = uncertainty_inputs(sample, {
        **cal, "invols_m_per_v": 2e-7, "invols_uncertainty_m_per_v": 0.1e-7, "invols_measured_on": "2026-12-01",
        "invols_method": "rigid stop", "force_sensitivity_n_per_v": 1e-6, "force_sensitivity_uncertainty_n_per_v": None})
    assert with_invols.force_from_invols and with_invols.force_rel == pytest.approx(math.hypot(0.1, 0.05))
    # A twin's model K_c and a sample without a stated uncertainty: nothing stated, nothing added.
    bare = uncertainty_inputs({"diameter_m": 200e-9}, {"source": "twin model", "kc_n_per_m": 5.0})
    assert bare.stated == () and bare.force_rel == 0.0 and bare.diameter_rel == 0.0
