"""The realistic fibril plant: spring law, exact linear dynamics, slack, creep, slip and rupture."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from controller import Hold, Program, Ramp, creep, ramp
from fibril_runs import NO_NOISE, run_program
from hardware.sim import (
    FibrilPlant, PaperPlant, PiezoParams, RealisticFibrilParams, SimulatedRig, TwinParams, sample_twin_params,
)
from hardware.sim.fibril_analytic import creep_compliance_per_pa, tangent_modulus_pa
from hardware.sim.fibril_plant import piezo_matrices

KC = 5.0
PERIOD = 1e-3
S0 = 10e-6


def test_defaults_match_the_science_notes() -> None:
    # The realistic fibril's defaults (docs/simulation.md): B = 76.8, A_t = 0.39 MPa, σ* = 3.5 MPa.
    p = RealisticFibrilParams()
    assert p.diameter_m == 200e-9 and p.length_m == 50e-6 and p.modulus_lin_pa == 300e6
    assert p.toe_exponent == pytest.approx(76.8, rel=1e-3)
    assert p.modulus_lin_pa * p.toe_modulus_ratio / p.toe_exponent == pytest.approx(0.39e6, rel=0.01)
    assert p.toe_end_stress_pa == pytest.approx(3.5e6, rel=0.01)
    # Stiffness E·A/L0: 0.019 N/m at zero strain, 0.19 N/m in the linear region.
    assert p.stiffness_n_per_m(tangent_modulus_pa(p, 0.0)) == pytest.approx(0.0188, rel=0.01)
    assert p.stiffness_n_per_m(tangent_modulus_pa(p, 0.05)) == pytest.approx(0.188, rel=0.01)


def test_spring_is_c1_continuous_at_the_end_of_the_toe() -> None:
    p = RealisticFibrilParams()
    e, h = p.toe_strain, 1e-7
    below, at, above = p.elastic_stress_pa(e - h), p.elastic_stress_pa(e), p.elastic_stress_pa(e + h)
    assert above - at == pytest.approx(at - below, rel=1e-4)  # no kink
    assert (above - at) / h == pytest.approx(p.modulus_lin_pa, rel=1e-4)
    assert (p.elastic_stress_pa(h) - p.elastic_stress_pa(0.0)) / h == pytest.approx(0.1 * p.modulus_lin_pa, rel=1e-4)
    assert p.elastic_stress_pa(-0.01) == 0.0


def test_params_validate_prony_lengths() -> None:
    with pytest.raises(ValueError):
        RealisticFibrilParams(prony_tau_s=(1.0, 10.0), prony_compliance_ratio=(0.1,))
    with pytest.raises(ValueError):
        RealisticFibrilParams(prony_tau_s=(0.0,), prony_compliance_ratio=(0.1,))


def _exact_linear_plant(fib: RealisticFibrilParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Independent model of piezo + cantilever + linear viscoelastic fibril, ZOH-exact (Φ, Γ, force row).

    State [q, q', ε_1..ε_n, ε_M]; the spring and cantilever are algebraic:
    σ = (q − L0 (Σε_i + ε_M)) / (L0/E + A/K_c).
    """
    a_p, b_p = piezo_matrices(PiezoParams())
    n_kv = len(fib.prony_tau_s)
    n = 2 + n_kv + 1
    area, l0 = fib.area_m2, fib.length_m
    c = 1.0 / (l0 / fib.modulus_lin_pa + area / KC)
    sigma_row = np.zeros(n)
    sigma_row[0] = c
    sigma_row[2:] = -c * l0
    a = np.zeros((n, n))
    a[:2, :2] = a_p
    for i, (tau, j) in enumerate(zip(fib.prony_tau_s, fib.prony_compliances_per_pa())):
        a[2 + i] = j * sigma_row / tau
        a[2 + i, 2 + i] -= 1.0 / tau
    assert fib.flow_viscosity_pa_s is not None
    a[-1] = sigma_row / fib.flow_viscosity_pa_s
    b = np.zeros(n)
    b[:2] = b_p
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a
    aug[:n, n] = b
    e = expm(aug * PERIOD)
    return e[:n, :n], e[:n, n], sigma_row * area


def test_linear_viscoelastic_plant_matches_an_independent_exact_discretisation() -> None:
    fib = RealisticFibrilParams().linear_viscoelastic()
    plant = FibrilPlant(PiezoParams(), fib, KC, PERIOD, S0)
    phi, gamma, force_row = _exact_linear_plant(fib)
    x = np.zeros(phi.shape[0])
    rng = np.random.default_rng(3)
    # Piecewise-constant piezo commands 5–15 µm above slack (the fibril stays taut).
    commands = np.repeat(S0 + rng.uniform(5e-6, 15e-6, 60), 50)
    errors, forces = [], []
    for u in commands:
        plant.advance(float(u))
        x = phi @ x + gamma * (u - S0)
        errors.append(plant.force_n - float(force_row @ x))
        forces.append(plant.force_n)
    # Same force to 1e-4 of its range: the plant's first-order-hold stress update is exact up to O(T²).
    assert np.max(np.abs(errors)) < 1e-4 * np.max(np.abs(forces))
    assert plant.x_p_m == pytest.approx(x[0] + S0, abs=1e-15)


def test_slack_position_is_zero_elongation_and_no_compression() -> None:
    plant = FibrilPlant(PiezoParams(), RealisticFibrilParams(), KC, PERIOD, S0)
    assert plant.force_n == 0.0 and plant.elongation_m == 0.0 and plant.slack
    for _ in range(200):
        plant.advance(S0 - 2e-6)  # pushing: the fibril buckles, carries nothing
    assert plant.force_n == 0.0 and plant.slack
    assert plant.elongation_m == pytest.approx(-2e-6, rel=1e-6)
    for _ in range(200):
        plant.advance(S0 + 2e-6)
    assert plant.force_n > 0 and not plant.slack
    # Static check of the instantaneous state: z = ΔL + F/K_c with ΔL = L0 ε_e at rest.
    plant.reset(S0 + 4e-6)
    e = plant.eps_e
    assert plant.force_n == pytest.approx(plant.fibril.elastic_stress_pa(e) * plant.area_m2, rel=1e-12)
    assert plant.fibril.length_m * e + plant.force_n / KC == pytest.approx(4e-6, rel=1e-12)


def test_twin_keeps_the_paper_plant_by_default_and_builds_the_realistic_one_for_a_sample() -> None:
    rig = SimulatedRig(TwinParams())
    rig.open()
    assert isinstance(rig.plant, PaperPlant)
    params = sample_twin_params(350e-9, 120e-6)
    rig = SimulatedRig(params)
    rig.open()
    assert isinstance(rig.plant, FibrilPlant)
    assert rig.plant.fibril.diameter_m == 350e-9 and rig.plant.fibril.length_m == 120e-6
    assert rig.true_force_n == 0.0 and rig.true_position_m == params.slack_position_m
    # The snapshot a run stores reproduces the twin.
    again = TwinParams.model_validate(rig.describe()["twin"])
    assert again == params


def test_slow_force_ramp_gives_toe_then_linear_stress_strain() -> None:
    # An elastic-only fibril (no creep, slip or rupture): the record must trace σ_e(ε) itself.
    fib = RealisticFibrilParams(
        prony_tau_s=(), prony_compliance_ratio=(), flow_viscosity_pa_s=None, yield_stress_pa=None,
        failure_stress_pa=None, failure_strain=None,
    )
    run = run_program(ramp(0.0, 0.2e-6, 1.6e-6, preload_s=0.2), fib)
    stress = run.f_n / fib.area_m2
    strain = run.strain
    taut = stress > 0.05e6
    expected = np.array([fib.elastic_stress_pa(e) for e in strain[taut]])
    assert np.max(np.abs(stress[taut] - expected)) < 0.005 * 50e6
    # Tangent modulus from the record: E_0 (= E_lin/10) at small strain, E_lin above ε* = 3 %.
    def slope(lo: float, hi: float) -> float:
        sel = (strain >= lo) & (strain <= hi)
        return float(np.polyfit(strain[sel], stress[sel], 1)[0])

    e_lin = fib.modulus_lin_pa
    assert slope(0.002, 0.004) == pytest.approx(tangent_modulus_pa(fib, 0.003), rel=0.03)
    assert tangent_modulus_pa(fib, 0.003) < 0.13 * e_lin
    assert slope(0.06, 0.12) == pytest.approx(e_lin, rel=0.01)


def test_slow_ramp_of_the_default_fibril_is_softer_than_its_spring_but_stiffer_than_relaxed() -> None:
    fib = RealisticFibrilParams()
    run = run_program(ramp(0.0, 0.1e-6, 1.2e-6, preload_s=0.2), fib)
    stress, strain = run.f_n / fib.area_m2, run.strain
    sel = (strain >= 0.07) & (strain <= 0.12)
    e_app = float(np.polyfit(strain[sel], stress[sel], 1)[0])
    relaxed = fib.modulus_lin_pa / (1.0 + sum(fib.prony_compliance_ratio))
    assert relaxed < e_app < 0.97 * fib.modulus_lin_pa


def test_creep_under_constant_stress_follows_the_model() -> None:
    # Default (toe) fibril held at 20 MPa, in the linear region: ε(t) = ε_e(σ) + σ (J(t) − 1/E_lin).
    fib = RealisticFibrilParams()
    hold_n = 20e6 * fib.area_m2
    program = creep(0.0, 0.2, hold_n, 0.01, 30.0)
    run = run_program(program, fib)
    sigma = 20e6
    eps_e = fib.toe_strain + (sigma - fib.toe_end_stress_pa) / fib.modulus_lin_pa
    t0 = 0.2 + 0.005  # load midpoint
    for tk in (1.0, 5.0, 29.0):
        i = int(np.searchsorted(run.t_s, t0 + tk))
        expected = eps_e + sigma * (float(creep_compliance_per_pa(fib, tk)) - 1.0 / fib.modulus_lin_pa)
        assert run.strain[i] == pytest.approx(expected, rel=2e-3)
    # The force stayed at the hold value (the controller is not the thing under test here).
    hold = run.t_s > 0.5
    assert np.max(np.abs(run.f_n[hold] / hold_n - 1.0)) < 5e-3


def test_viscoplastic_slip_above_yield_is_permanent() -> None:
    fib = RealisticFibrilParams(failure_strain=None, failure_stress_pa=None, prony_tau_s=(), prony_compliance_ratio=())
    sigma = 70e6
    program = Program([
        Hold(0.0, 0.1), Ramp(0.0, sigma * fib.area_m2, 1.0), Hold(sigma * fib.area_m2, 2.0),
        Ramp(sigma * fib.area_m2, 0.3e6 * fib.area_m2, 1.0), Hold(0.3e6 * fib.area_m2, 0.5),
    ])
    run = run_program(program, fib)
    plant = run.rig.plant
    assert isinstance(plant, FibrilPlant)
    # Slip rate (σ − σ_y)/η_p during the hold; a little more during the ramps above yield.
    hold_slip = (sigma - 60e6) / fib.slip_viscosity_pa_s * 2.0
    assert hold_slip < plant.eps_plastic < 1.5 * hold_slip
    # Unloaded to 0.3 MPa the strain keeps the slip (and the flow).
    eps_e = math.log1p(0.3e6 / (fib.modulus_lin_pa * fib.toe_modulus_ratio / fib.toe_exponent)) / fib.toe_exponent
    assert run.strain[-1] == pytest.approx(eps_e + plant.eps_plastic + plant.eps_flow, rel=2e-3)


@pytest.mark.parametrize("criterion", ["strain", "stress"])
def test_rupture_drops_the_force_to_zero_for_good(criterion: str) -> None:
    if criterion == "stress":
        fib = RealisticFibrilParams(failure_strain=None, yield_stress_pa=None)
    else:
        fib = RealisticFibrilParams()
    program = ramp(0.0, 1.0e-6, 4.0e-6, preload_s=0.1)
    run = run_program(program, fib)
    plant = run.rig.plant
    assert isinstance(plant, FibrilPlant)
    assert plant.ruptured and plant.rupture_force_n is not None and plant.rupture_time_s is not None
    assert plant.rupture_strain is not None
    if criterion == "stress":
        assert plant.rupture_force_n == pytest.approx(100e6 * fib.area_m2, rel=5e-3)
    else:
        assert plant.rupture_strain == pytest.approx(0.35, abs=1e-3)
        assert plant.rupture_force_n < 100e6 * fib.area_m2
    after = run.t_s >= plant.rupture_time_s - 0.5e-3
    before = ~after
    assert np.all(run.f_n[after] == 0.0)  # no noise in this run: exactly zero from then on
    assert np.max(run.f_n[before]) == pytest.approx(plant.rupture_force_n, rel=0.01)
    assert run.rig.true_force_n == 0.0
