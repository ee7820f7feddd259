"""DMA analysis: hand-checked signals, then E′ and E″ recovered from the twin against the model's closed form."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.analysis import ANALYSIS_VERSION, AnalysisError, analyze_dma, sine_windows
from app.analysis.dma import SineWindow
from controller import sine
from fibril_runs import NO_NOISE, run_program
from hardware.sim import RealisticFibrilParams, SensorParams
from hardware.sim.fibril_analytic import complex_modulus_pa, storage_loss_moduli_pa

D, L0, KC = 200e-9, 50e-6, 5.0
AREA = math.pi * D ** 2 / 4


def _synthetic(strain: np.ndarray, stress: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(force, piezo position) of a record whose fibril strain and stress are given (zero elongation at x_p = 10 µm)."""
    f = stress * AREA
    return f, 10e-6 + strain * L0 + f / KC


def _record(freq: float, cycles: int, pre_s: float = 0.5) -> tuple[np.ndarray, list[SineWindow]]:
    t = np.arange(int(round((pre_s + cycles / freq) / 1e-3))) * 1e-3
    return t, [SineWindow(freq, pre_s, cycles, 0.0, 0.0)]


def test_pure_spring_has_no_loss() -> None:
    e = 250e6
    t, windows = _record(2.0, 10)
    tau = t - 0.5
    stress = 20e6 + 4e6 * np.sin(2 * np.pi * 2.0 * tau) * (tau >= 0)
    f, x = _synthetic(stress / e, stress)
    p = analyze_dma(t, f, x, windows, diameter_m=D, length_m=L0, kc_n_per_m=KC).points[0]
    assert abs(p.tan_delta) < 1e-9 and abs(p.loss_modulus_pa) < 1e-9 * e
    assert p.storage_modulus_pa == pytest.approx(e, rel=1e-9)
    assert p.stress_amplitude_pa == pytest.approx(4e6, rel=1e-9)
    assert p.cycles_skipped == 3 and p.cycles_analysed == 7 and p.n_samples == 3500
    assert abs(p.loop_area_j_per_m3) < 1e-6 * p.stress_amplitude_pa * p.strain_amplitude


def test_kelvin_voigt_unit_has_loss_modulus_omega_eta_even_with_drift() -> None:
    # σ = E ε + η dε/dt for ε = ε_a sin ωt + slow creep drift: E′ = E, E″ = ωη exactly.
    e, eta, freq = 200e6, 3e6, 5.0
    w = 2 * np.pi * freq
    t, windows = _record(freq, 20)
    tau = t - 0.5
    drift = 0.01 + 2e-3 * t  # strain drifting linearly with time
    strain = drift + 0.01 * np.sin(w * tau)
    stress = e * strain + eta * (2e-3 + 0.01 * w * np.cos(w * tau))
    f, x = _synthetic(strain, stress)
    p = analyze_dma(t, f, x, windows, diameter_m=D, length_m=L0, kc_n_per_m=KC).points[0]
    assert p.storage_modulus_pa == pytest.approx(e, rel=1e-9)
    assert p.loss_modulus_pa == pytest.approx(w * eta, rel=1e-9)
    assert p.tan_delta == pytest.approx(w * eta / e, rel=1e-9)
    assert p.phase_rad == pytest.approx(math.atan2(w * eta, e), rel=1e-9)
    assert p.elongation_drift_m_per_s == pytest.approx(2e-3 * L0, rel=1e-9)
    # Loss per cycle π σ_a ε_a sin δ, and the loop area of the (detrended) data agrees.
    w_cycle = math.pi * p.stress_amplitude_pa * p.strain_amplitude * math.sin(p.phase_rad)
    assert p.loss_per_cycle_j_per_m3 == pytest.approx(w_cycle, rel=1e-12)
    assert p.loop_area_j_per_m3 == pytest.approx(w_cycle, rel=2e-3)
    # Storage and loss compliance: J′ = E′/|E*|², J″ = E″/|E*|².
    e_abs2 = e ** 2 + (w * eta) ** 2
    assert p.storage_compliance_per_pa == pytest.approx(e / e_abs2, rel=1e-9)
    assert p.loss_compliance_per_pa == pytest.approx(w * eta / e_abs2, rel=1e-9)


def test_second_harmonic_ratio_flags_a_nonlinear_response() -> None:
    t, windows = _record(1.0, 8)
    tau = t - 0.5
    strain = 0.05 + 0.01 * np.sin(2 * np.pi * tau) + 0.0008 * np.sin(4 * np.pi * tau + 0.3)
    stress = 300e6 * (strain - 0.04)
    f, x = _synthetic(strain, stress)
    res = analyze_dma(t, f, x, windows, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    p = res.points[0]
    assert p.elongation_harmonic2_ratio == pytest.approx(0.08, rel=1e-6)
    assert p.force_harmonic2_ratio == pytest.approx(0.08, rel=1e-6)
    assert any("2nd harmonic" in w for w in res.warnings)


def test_too_few_cycles_and_too_short_a_skip_are_refused() -> None:
    t, windows = _record(2.0, 3)
    f, x = _synthetic(np.full(t.size, 0.05), np.full(t.size, 1e6))
    res = analyze_dma(t, f, x, windows, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    assert res.points == () and "none after skipping 3" in res.warnings[0]
    with pytest.raises(AnalysisError):
        analyze_dma(t, f, x, windows, diameter_m=D, length_m=L0, kc_n_per_m=KC, skip_cycles=2)
    with pytest.raises(AnalysisError):
        analyze_dma(t, f, x, windows, diameter_m=-1.0, length_m=L0, kc_n_per_m=KC)


def test_windows_come_from_the_program() -> None:
    program = sine(0.6e-6, 0.15e-6, [1.0, 5.0], [5, 10], preload_s=2.0, rest_s=0.5)
    w = sine_windows(program)
    assert [(x.frequency_hz, x.start_s, x.cycles) for x in w] == [(1.0, 2.0, 5), (5.0, 7.5, 10)]


def _sweep(fib: RealisticFibrilParams, sensors: SensorParams, cycles: list[int], force_scale: float = 1.0):  # type: ignore[no-untyped-def]
    freqs = [1.0, 2.0, 5.0, 10.0]
    # Mean 19 MPa ± 4.8 MPa (d = 200 nm): taut, well inside the linear region (σ* = 3.5 MPa).
    program = sine(0.6e-6 * force_scale, 0.15e-6 * force_scale, freqs, cycles, preload_s=5.0)
    run = run_program(program, fib, sensors=sensors)
    return analyze_dma(
        run.t_s, run.f_n, run.x_p_m, program, diameter_m=fib.diameter_m, length_m=fib.length_m, kc_n_per_m=KC
    )


def _assert_recovers(res, fib: RealisticFibrilParams, e1_rel: float, e2_rel: float) -> None:  # type: ignore[no-untyped-def]
    assert len(res.points) == 4 and not res.warnings
    for p in res.points:
        e1, e2 = storage_loss_moduli_pa(fib, p.frequency_hz)
        assert p.storage_modulus_pa == pytest.approx(e1, rel=e1_rel), p.frequency_hz
        assert p.loss_modulus_pa == pytest.approx(e2, rel=e2_rel), p.frequency_hz
        assert p.tan_delta == pytest.approx(e2 / e1, rel=e2_rel + e1_rel)
        assert p.elongation_harmonic2_ratio < 0.01


def test_dma_on_the_twin_recovers_the_linear_viscoelastic_moduli_without_noise() -> None:
    # Spring E_lin + Prony units (0.1, 1, 10, 100 s) + flow dashpot, in series: E*(ω) in closed form.
    fib = RealisticFibrilParams().linear_viscoelastic()
    res = _sweep(fib, NO_NOISE, [8, 13, 23, 43])
    _assert_recovers(res, fib, e1_rel=0.01, e2_rel=0.05)
    # The sweep spans tan δ from 0.031 at 1 Hz down to 0.009 at 10 Hz (docs/simulation.md, the realistic twin).
    assert res.points[0].tan_delta == pytest.approx(0.031, abs=0.002)
    assert res.points[-1].tan_delta == pytest.approx(0.009, abs=0.001)


def test_dma_on_the_twin_recovers_the_moduli_with_realistic_sensor_noise() -> None:
    # Default sensors: 3 nN force noise (the TU Wien probe's ~10 nN p-p), 0.3 nm position noise, ADC steps.
    # The phase error is about σ_F/(F_a √(N/2)): with F_a = 0.34 µN (d = 300 nm) and 10 s per frequency
    # that is 1.2e-4 rad, 1.4 % of E″ at 10 Hz (δ = 0.009), so 5 % is a 3.5σ bound.
    fib = RealisticFibrilParams(diameter_m=300e-9).linear_viscoelastic()
    res = _sweep(fib, SensorParams(), [13, 23, 53, 103], force_scale=(300 / 200) ** 2)
    _assert_recovers(res, fib, e1_rel=0.01, e2_rel=0.05)
    assert not [w for w in res.warnings if "at the noise" in w]  # a real test is not flagged


def test_dma_of_the_realistic_toe_fibril_in_its_linear_region_matches_the_linear_part() -> None:
    fib = RealisticFibrilParams()
    res = _sweep(fib, NO_NOISE, [8, 13, 23, 43])
    _assert_recovers(res, fib, e1_rel=0.01, e2_rel=0.05)
    # Strain mean well above the toe (ε* = 3 %).
    assert all(p.strain_mean > 0.06 for p in res.points)


def test_result_is_json_with_the_analysis_version() -> None:
    e = 250e6
    t, windows = _record(2.0, 6)
    stress = 20e6 + 4e6 * np.sin(2 * np.pi * 2.0 * (t - 0.5))
    f, x = _synthetic(stress / e, stress)
    res = analyze_dma(t, f, x, windows, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    doc = json.loads(json.dumps(res.as_dict()))
    assert doc["analysis_version"] == ANALYSIS_VERSION
    assert doc["points"][0]["storage_modulus_pa"] == pytest.approx(e, rel=1e-9)
    assert res.table()[0]["frequency_hz"] == 2.0
    assert complex_modulus_pa(RealisticFibrilParams(), 1.0).imag > 0


def test_a_sine_drowned_in_noise_is_flagged_and_one_above_it_is_not() -> None:
    """Amplitude against its standard error σ·√(2/n): pure noise is flagged, a sine of 50 standard errors is not."""
    rng = np.random.default_rng(7)
    t, windows = _record(2.0, 10)
    tau = t - 0.5
    sigma_f = 3e-9  # the twin's force noise [N]
    n = int(np.count_nonzero(tau >= 1.5))  # the 7 cycles after the 3 skipped
    se = sigma_f * math.sqrt(2 / n)
    for amp_n, flagged in ((0.0, True), (50 * se, False)):
        f = 1e-6 + amp_n * np.sin(2 * np.pi * 2.0 * tau) * (tau >= 0) + rng.normal(0, sigma_f, t.size)
        x = 10e-6 + (f / AREA) / 250e6 * L0 + f / KC + rng.normal(0, 0.3e-9, t.size)
        res = analyze_dma(t, f, x, windows, diameter_m=D, length_m=L0, kc_n_per_m=KC)
        noisy = [w for w in res.warnings if "force amplitude is at the noise" in w]
        assert bool(noisy) is flagged, res.warnings
