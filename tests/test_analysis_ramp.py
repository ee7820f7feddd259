"""Ramp (tensile) analysis: on a hand-built stress–strain record, and on ramps to rupture on the realistic twin.

The twin's truths are worked out here from its parameters, independently of the analysis:

- linear region: σ = σ* + E_lin (ε_e − ε*), so the modulus line meets zero stress at ε* − σ*/E_lin;
- slip above σ_y at a stress rate σ̇ (a force ramp): ε_p = (σ − σ_y)²/(2 η_p σ̇), so the 0.2 % offset
  yield stress is σ_y + √(2·0.002·η_p σ̇) and the strain at σ is ε_e(σ) + ε_p(σ);
- rupture at σ_f (or at ε_f); toughness ∫σ dε = σ_b ε_b − ∫₀^{σ_b} ε(σ) dσ (integration by parts).

Creep units and flow make a ramp's slope depend on its rate (the twin's tangent is 1/J(t) in its
linear region), so the modulus-equals-E_lin tests use the twin's elastic–viscoplastic fibril (no
Prony units, no flow); the default fibril's ramp is checked against its own closed form instead.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from app.analysis import AnalysisError, TensileResult, analyze_tensile, rupture_point
from app.analysis.tensile import YIELD_OFFSET
from controller import ramp
from controller.safety import RuptureDetector
from fibril_runs import KC_N_PER_M, Run, run_program
from hardware.sim import FibrilPlant, RealisticFibrilParams, SensorParams

D, L0, KC = 200e-9, 50e-6, 5.0
AREA = math.pi * D ** 2 / 4
RATE_N_PER_S = 0.2e-6


def _record_from_stress_strain(stress: np.ndarray, strain: np.ndarray, x0: float = 10e-6) -> tuple[np.ndarray, ...]:
    """(t, F, x_p) of a record whose fibril follows (σ, ε): x_p = x0 + ε L0 + F/K_c, 1 ms ticks."""
    f = stress * AREA
    x = x0 + strain * L0 + f / KC
    return np.arange(f.size) * 1e-3, f, x


def test_bilinear_record_gives_its_modulus_yield_strength_and_work() -> None:
    # Linear E1 to σ_y, then linear hardening E2 to the break; the detector fires one tick after the
    # break (force gone), and a stored tick after the detector's (force higher than any) must be ignored.
    e1, e2, sy, sb = 400e6, 100e6, 50e6, 90e6
    stress = np.linspace(0.0, sb, 9001)
    strain = np.where(stress <= sy, stress / e1, sy / e1 + (stress - sy) / e2)
    t, f, x = _record_from_stress_strain(stress, strain)
    f = np.concatenate([f, [0.0, 2 * f[-1]]])
    x = np.concatenate([x, [x[-1], x[-1]]])
    t = np.arange(f.size) * 1e-3
    seq = f.size - 2
    res = analyze_tensile(t, f, x, ramp(0.0, 1e-6, 3e-6), diameter_m=D, length_m=L0, kc_n_per_m=KC, rupture_seq=seq)
    assert res.ruptured and res.rupture is not None
    assert res.rupture.seq == seq and res.rupture.break_seq == seq - 1, "the break is before the drop, never after"
    assert res.modulus_pa == pytest.approx(e1, rel=1e-6) and res.modulus_r2 == pytest.approx(1.0, abs=1e-9)
    assert res.modulus_fit_strain[1] <= sy / e1 + 1e-9, "the steepest window lies on the first line"
    assert res.toe_strain == pytest.approx(0.0, abs=1e-6)
    # Offset yield: (σ − σ_y)(1/E2 − 1/E1) = 0.002.
    want_yield = sy + YIELD_OFFSET / (1 / e2 - 1 / e1)
    assert res.yield_stress_pa == pytest.approx(want_yield, rel=1e-3)
    assert res.yield_strain == pytest.approx(sy / e1 + (want_yield - sy) / e2, rel=1e-3)
    assert res.ultimate_stress_pa == pytest.approx(sb, rel=1e-12)
    eps_b = sy / e1 + (sb - sy) / e2
    assert res.strain_at_break == pytest.approx(eps_b, rel=1e-9)
    work = 0.5 * sy * sy / e1 + 0.5 * (sy + sb) * (sb - sy) / e2
    assert res.toughness_j_per_m3 == pytest.approx(work, rel=1e-6)
    assert res.rupture.force_n == pytest.approx(sb * AREA, rel=1e-12)
    json.dumps(res.as_dict())


def test_a_ramp_without_rupture_has_no_break_and_says_so() -> None:
    stress = np.linspace(0.0, 40e6, 4001)
    t, f, x = _record_from_stress_strain(stress, stress / 300e6)
    res = analyze_tensile(t, f, x, None, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    assert not res.ruptured and res.rupture is None
    assert res.strain_at_break is None and res.toughness_j_per_m3 is None and res.yield_stress_pa is None
    assert res.ultimate_stress_pa == pytest.approx(40e6)
    assert any("did not rupture" in w for w in res.warnings) and any("no yield" in w for w in res.warnings)


def test_a_record_without_strain_growth_is_refused() -> None:
    t = np.arange(100) * 1e-3
    f = np.linspace(0, 1e-6, 100)
    with pytest.raises(AnalysisError):
        analyze_tensile(t, f, 10e-6 + f / KC, None, diameter_m=D, length_m=L0, kc_n_per_m=KC)


def test_rupture_point_takes_the_largest_force_up_to_the_detector_tick() -> None:
    t = np.arange(30) * 1e-3
    f = np.concatenate([np.linspace(0, 1e-6, 20), [1.1e-6, 0.0, 0.0, 5e-6], np.zeros(6)])
    eps = np.arange(30) * 0.01
    p = rupture_point(t, f, eps, 22)
    assert (p.break_seq, p.force_n, p.strain, p.seq) == (20, 1.1e-6, pytest.approx(0.2), 22)


def _elastic_viscoplastic(**kw: object) -> RealisticFibrilParams:
    """The twin's fibril without creep units or flow: toe–linear spring, slip above σ_y, rupture."""
    return RealisticFibrilParams(prony_tau_s=(), prony_compliance_ratio=(), flow_viscosity_pa_s=None, **kw)


def _strain_at(fib: RealisticFibrilParams, sigma: float, stress_rate: float) -> float:
    """ε(σ) of the elastic–viscoplastic fibril on a stress ramp from zero at `stress_rate`."""
    assert fib.yield_stress_pa is not None
    slip = max(0.0, sigma - fib.yield_stress_pa) ** 2 / (2 * fib.slip_viscosity_pa_s * stress_rate)
    return fib.elastic_strain(sigma) + slip


def _ramp_to_rupture(fib: RealisticFibrilParams, seed: int = 3) -> tuple[Run, TensileResult]:
    program = ramp(0.0, RATE_N_PER_S, 6e-6, preload_s=0.2)
    run = run_program(program, fib, sensors=SensorParams(), seed=seed, rupture=RuptureDetector())
    plant = run.rig.plant
    assert isinstance(plant, FibrilPlant) and plant.ruptured and run.rupture_seq is not None, "broken, and seen broken"
    res = analyze_tensile(run.t_s, run.f_n, run.x_p_m, program, diameter_m=fib.diameter_m, length_m=fib.length_m,
                          kc_n_per_m=KC_N_PER_M, rupture_seq=run.rupture_seq)
    return run, res


@pytest.mark.parametrize("governs", ["stress", "strain"])
def test_ramp_to_rupture_on_the_twin_gives_its_modulus_yield_strength_and_break(governs: str) -> None:
    # "stress": breaks at σ_f (no strain criterion); "strain": breaks at ε_f = 0.3 (no stress criterion).
    fib = _elastic_viscoplastic(failure_strain=None) if governs == "stress" else \
        _elastic_viscoplastic(failure_stress_pa=None, failure_strain=0.3)
    run, res = _ramp_to_rupture(fib)
    sigma_rate = RATE_N_PER_S / fib.area_m2
    e_lin = fib.modulus_lin_pa
    assert fib.yield_stress_pa is not None
    # Break: the closed form's stress and strain at the criterion.
    if governs == "stress":
        assert fib.failure_stress_pa is not None
        sigma_b = fib.failure_stress_pa
        eps_b = _strain_at(fib, sigma_b, sigma_rate)
    else:
        assert fib.failure_strain is not None
        eps_b = fib.failure_strain
        sigma_b = brentq(lambda s: _strain_at(fib, s, sigma_rate) - eps_b, 1e6, 1e9, xtol=1.0)
    assert res.ultimate_stress_pa == pytest.approx(sigma_b, rel=0.02)
    assert res.strain_at_break == pytest.approx(eps_b, rel=0.02)
    assert res.rupture is not None and res.rupture.force_n == pytest.approx(sigma_b * fib.area_m2, rel=0.02)
    assert res.rupture.strain == res.strain_at_break
    assert res.rupture.seq - 10 < res.rupture.break_seq <= res.rupture.seq == run.t_s.size - 1
    # Modulus and toe.
    assert res.modulus_pa == pytest.approx(e_lin, rel=0.02)
    assert res.modulus_r2 > 0.99
    assert res.toe_strain == pytest.approx(fib.toe_strain - fib.toe_end_stress_pa / e_lin, rel=0.02)
    # 0.2 % offset yield: σ_y + √(2·0.002·η_p·σ̇), if it comes before the break.
    want_yield = fib.yield_stress_pa + math.sqrt(2 * YIELD_OFFSET * fib.slip_viscosity_pa_s * sigma_rate)
    assert want_yield < sigma_b
    assert res.yield_stress_pa == pytest.approx(want_yield, rel=0.05)
    assert res.yield_strain == pytest.approx(_strain_at(fib, want_yield, sigma_rate), rel=0.05)
    # Toughness: σ_b ε_b − ∫ε(σ) dσ.
    integral, _ = quad(lambda s: _strain_at(fib, s, sigma_rate), 0.0, sigma_b, points=[fib.toe_end_stress_pa,
                                                                                       fib.yield_stress_pa], limit=200)
    assert res.toughness_j_per_m3 == pytest.approx(sigma_b * eps_b - integral, rel=0.02)


def test_ramp_on_the_default_twin_is_as_stiff_as_its_creep_compliance_allows() -> None:
    # With creep units and flow the strain under a stress ramp σ̇ t (from t = 0 at the ramp's start) is
    # ε(t) = ε_e(σ) + σ̇ ∫₀ᵗ (J(u) − 1/E_lin) du: the analysis's window must have the slope of that curve.
    fib = RealisticFibrilParams()
    run, res = _ramp_to_rupture(fib)
    sigma_rate = RATE_N_PER_S / fib.area_m2
    t = run.t_s - 0.2
    sel = (t > 0) & (run.strain >= res.modulus_fit_strain[0]) & (run.strain < res.modulus_fit_strain[1])
    tt = t[sel]
    visc = np.zeros_like(tt)
    for tau, j in zip(fib.prony_tau_s, fib.prony_compliances_per_pa()):
        visc += j * (tt - tau * -np.expm1(-tt / tau))
    assert fib.flow_viscosity_pa_s is not None
    visc += tt ** 2 / (2 * fib.flow_viscosity_pa_s)
    sigma = sigma_rate * tt
    assert fib.yield_stress_pa is not None and np.all(sigma < fib.yield_stress_pa), "the window is below yield"
    eps_model = np.array([fib.elastic_strain(s) for s in sigma]) + sigma_rate * visc
    want = float(np.polyfit(eps_model, sigma, 1)[0])
    assert res.modulus_pa == pytest.approx(want, rel=0.02)
    assert res.modulus_pa < 0.95 * fib.modulus_lin_pa, "softer than the spring alone: the ramp is slow for the creep units"


def test_any_run_that_breaks_its_fibril_carries_its_rupture_point_even_without_a_diameter() -> None:
    """A creep loaded past the fibril's strength: its analysis (here an error, the hold never came) has the break."""
    from app.loop import COL, NCOL
    from app.protocols import CreepProtocol
    from app.runs.analysis import analyze_run

    fib = RealisticFibrilParams()
    proto = CreepProtocol(preload_uN=0.1, preload_s=0.3, hold_uN=4.0, ramp_s=1.0, hold_s=2.0)
    run = run_program(proto.program(), fib, sensors=SensorParams(), seed=5, rupture=RuptureDetector())
    assert run.rupture_seq is not None and run.rupture_seq == run.t_s.size - 1
    rows = np.zeros((run.t_s.size, NCOL))
    for name, col in (("t_s", run.t_s), ("f_n", run.f_n), ("x_p_m", run.x_p_m), ("strain", run.strain)):
        rows[:, COL[name]] = col
    window = slice(run.rupture_seq - 9, run.rupture_seq + 1)
    j = run.rupture_seq - 9 + int(np.argmax(run.f_n[window]))
    x_el = run.x_p_m - run.f_n / KC_N_PER_M
    for sample in ({"diameter_m": fib.diameter_m, "length_m": fib.length_m}, {"diameter_m": None, "length_m": fib.length_m}):
        a = analyze_run("creep", proto.model_dump(), rows, sample, KC_N_PER_M, run.rupture_seq)
        assert a["error"], "the record ends before the hold"
        p = a["rupture"]
        assert (p["seq"], p["break_seq"], p["force_n"]) == (run.rupture_seq, j, run.f_n[j])
        # The strain the loop recorded, from the run's own reference (its start at rest): the record's first
        # sample within the noise of one reading.
        assert p["strain"] == pytest.approx(run.strain[j], rel=1e-12)
        assert p["strain"] == pytest.approx((x_el[j] - x_el[0]) / fib.length_m, rel=1e-3)
    no_length = analyze_run("creep", proto.model_dump(), rows, {"diameter_m": fib.diameter_m, "length_m": None},
                            KC_N_PER_M, run.rupture_seq)
    assert no_length["rupture"]["force_n"] == run.f_n[j] and no_length["rupture"]["strain"] is None
    # Not ruptured: no rupture point.
    assert "rupture" not in analyze_run("creep", proto.model_dump(), rows, sample, KC_N_PER_M)
