"""The simulated twin: plant poles and statics, exact ZOH against an independent ODE solve, sensors, travel."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from hardware import Rig, RigLimits
from hardware.sim import LinearFibrilParams, PaperPlant, PiezoParams, SensorParams, SimulatedRig, TwinParams
from hardware.sim.paper_plant import continuous_matrices

TS = 1e-3
QUIET = SensorParams(force_noise_n=0.0, force_lsb_n=0.0, position_noise_m=0.0, position_lsb_m=0.0)


def _sorted(z: np.ndarray) -> np.ndarray:
    return np.sort_complex(np.asarray(z, complex))


def test_piezo_bandwidth_is_the_minus_3db_frequency() -> None:
    for bw, zeta in ((150.0, 0.7), (150.0, 0.4), (80.0, 1.0)):
        p = PiezoParams(bandwidth_hz=bw, damping=zeta)
        wn = p.natural_frequency_rad_s()
        _, h = signal.freqs([wn * wn], [1, 2 * zeta * wn, wn * wn], worN=[2 * math.pi * bw])
        assert abs(h[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-9)


def test_continuous_poles_are_piezo_and_cantilever_fibril_poles() -> None:
    piezo, fib = PiezoParams(), LinearFibrilParams(ke_m_per_n_s=0.0)
    a, _ = continuous_matrices(piezo, fib, 5.0)
    wn, z = piezo.natural_frequency_rad_s(), piezo.damping
    piezo_poles = np.roots([1, 2 * z * wn, wn * wn])
    fibril_poles = np.roots([fib.mf_kg, fib.df_ns_per_m, fib.kf_n_per_m + 5.0])  # M s² + D s + K + K_c
    expected = np.concatenate([piezo_poles, fibril_poles, [0.0]])  # x_ext is a pure integrator (K_e = 0: idle)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(a)), _sorted(expected), rtol=1e-9, atol=1e-9)
    assert np.min(fibril_poles.real) < -4000  # the fast pole that rules out forward Euler at 1 kHz


def test_discrete_poles_sit_at_exp_of_continuous_poles() -> None:
    plant = PaperPlant(PiezoParams(), LinearFibrilParams(), 5.0, TS, 10e-6)
    a, _ = continuous_matrices(PiezoParams(), LinearFibrilParams(), 5.0)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(plant.phi)), _sorted(np.exp(np.linalg.eigvals(a) * TS)), rtol=1e-9, atol=1e-12)


def test_held_piezo_offset_gives_series_spring_force() -> None:
    """Hold the piezo d above slack (K_e = 0): the force settles at K_c K_f/(K_c + K_f)·d."""
    fib = LinearFibrilParams(ke_m_per_n_s=0.0, kf_n_per_m=0.5)
    plant = PaperPlant(PiezoParams(), fib, 5.0, TS, 10e-6)
    d = 2e-6
    for _ in range(5000):
        plant.advance(10e-6 + d)
    assert plant.force_n == pytest.approx(5.0 * 0.5 / 5.5 * d, rel=1e-9)
    assert plant.x_p_m == pytest.approx(10e-6 + d, rel=1e-12)
    # reset() starts right in that state: advancing with the same command changes nothing.
    plant.reset(10e-6 + d)
    f0 = plant.force_n
    assert f0 == pytest.approx(5.0 * 0.5 / 5.5 * d, rel=1e-12)
    for _ in range(100):
        plant.advance(10e-6 + d)
    assert plant.force_n == pytest.approx(f0, rel=1e-12)


def test_plastic_extension_relaxes_force_at_rate_ke_f() -> None:
    """Eq. 19: x_ext' = K_e f; with the piezo held the force therefore decays."""
    fib = LinearFibrilParams(ke_m_per_n_s=0.33)
    plant = PaperPlant(PiezoParams(), fib, 5.0, TS, 10e-6)
    plant.reset(12e-6)
    f0 = plant.force_n
    plant.advance(12e-6)
    assert plant.x_ext == pytest.approx(0.33 * f0 * TS, rel=1e-3)
    for _ in range(2000):
        plant.advance(12e-6)
    assert plant.force_n < 0.9 * f0


def test_exact_zoh_matches_an_independent_fine_integration() -> None:
    piezo, fib = PiezoParams(bandwidth_hz=150.0, damping=0.6), LinearFibrilParams(kf_n_per_m=0.4, ke_m_per_n_s=0.33)
    kc, s0 = 5.0, 10e-6
    plant = PaperPlant(piezo, fib, kc, TS, s0)
    wn, z = piezo.natural_frequency_rad_s(), piezo.damping
    m, d, k, ke = fib.mf_kg, fib.df_ns_per_m, fib.kf_n_per_m, fib.ke_m_per_n_s

    def rhs(_t: float, y: np.ndarray, v: float) -> list[float]:
        q, qd, xe, ve, xx = y
        f = kc * (q - xe - xx)  # eq. 1–2
        return [qd, wn * wn * (v - q) - 2 * z * wn * qd, ve, (f - d * ve - k * xe) / m, ke * f]  # eq. 3, 19

    rng = np.random.default_rng(5)
    commands = s0 + rng.uniform(0, 3e-6, 30)
    y = np.zeros(5)
    for u in commands:
        plant.advance(float(u))
        sol = solve_ivp(rhs, (0.0, TS), y, args=(u - s0,), method="DOP853", rtol=1e-11, atol=1e-18)
        y = sol.y[:, -1]
        assert plant.x_p_m - s0 == pytest.approx(y[0], rel=1e-9, abs=1e-18)
        assert plant.force_n == pytest.approx(kc * (y[0] - y[2] - y[4]), rel=1e-9, abs=1e-18)


def _open(**kw: object) -> SimulatedRig:
    rig = SimulatedRig(TwinParams(**kw))  # type: ignore[arg-type]
    rig.open()
    return rig


def _reads(rig: SimulatedRig, n: int, command: float | None = None) -> np.ndarray:
    out = np.empty((n, 2))
    for i in range(n):
        out[i] = rig.read()
        rig.command(rig.true_position_m if command is None else command)
    return out


def test_twin_is_a_rig() -> None:
    assert isinstance(SimulatedRig(), Rig)


def test_twin_is_deterministic_for_a_seed() -> None:
    a = _reads(_open(seed=7), 3000, 12e-6)
    b = _reads(_open(seed=7), 3000, 12e-6)
    c = _reads(_open(seed=8), 3000, 12e-6)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_force_noise_has_the_configured_std() -> None:
    sensors = SensorParams(force_noise_n=3e-9, force_lsb_n=0.0, position_noise_m=0.0, position_lsb_m=0.0)
    rig = _open(sensors=sensors, seed=1)
    f = _reads(rig, 20_000)[:, 0]  # at rest at zero force, across many noise blocks
    assert np.std(f) == pytest.approx(3e-9, rel=0.03)
    assert abs(np.mean(f)) < 4 * 3e-9 / math.sqrt(20_000)
    quiet = _reads(_open(sensors=QUIET), 100)
    assert np.all(quiet[:, 0] == 0.0)


def test_position_noise_has_the_configured_std() -> None:
    sensors = SensorParams(force_noise_n=0.0, force_lsb_n=0.0, position_noise_m=2e-9, position_lsb_m=0.0)
    rig = _open(sensors=sensors, seed=2)
    x = _reads(rig, 20_000, 10e-6)[:, 1]
    assert np.std(x) == pytest.approx(2e-9, rel=0.03)


def test_force_reading_is_quantised_to_the_adc_step() -> None:
    lsb = 0.5e-9
    sensors = SensorParams(force_noise_n=0.0, force_lsb_n=lsb, position_noise_m=0.0, position_lsb_m=0.0)
    rig = _open(sensors=sensors)
    for u in np.linspace(10e-6, 11e-6, 200):
        f, _ = rig.read()
        true = rig.true_force_n
        assert f / lsb == pytest.approx(round(f / lsb), abs=1e-6)
        assert abs(f - true) <= lsb / 2 + 1e-21
        rig.command(float(u))
    assert len({round(rig.read()[0] / lsb) for _ in range(3)}) == 1


def test_position_reading_is_quantised_to_the_adc_step() -> None:
    lsb = 100e-6 / 2**18
    rig = _open(sensors=SensorParams(force_noise_n=0.0, force_lsb_n=0.0, position_noise_m=0.0, position_lsb_m=lsb))
    rig.command(10.3e-6)
    _, x = rig.read()
    assert x / lsb == pytest.approx(round(x / lsb), abs=1e-6)
    assert abs(x - rig.true_position_m) <= lsb / 2 * (1 + 1e-9)


def test_command_is_clamped_to_the_travel() -> None:
    rig = _open(sensors=QUIET, limits=RigLimits(x_min_m=0.0, x_max_m=100e-6))
    for _ in range(200):
        rig.command(250e-6)
    assert rig.true_position_m == pytest.approx(100e-6, rel=1e-6)
    for _ in range(200):
        rig.command(-5e-6)
    assert rig.true_position_m == pytest.approx(0.0, abs=1e-12)


def test_stop_holds_the_last_command_and_nan_never_reaches_the_piezo() -> None:
    rig = _open(sensors=QUIET)
    for _ in range(200):
        rig.command(12e-6)
    rig.stop()
    rig.stop()  # idempotent
    for _ in range(200):
        rig.command(50e-6)
    assert rig.true_position_m == pytest.approx(12e-6, rel=1e-6)
    rig.rearm()
    for _ in range(50):
        rig.command(float("nan"))
    assert rig.true_position_m == pytest.approx(12e-6, rel=1e-6)


def test_model_error_scales_the_true_fibril() -> None:
    """model_error: true K_f, D_f, M_f = nominal × (1 + model_error): static force follows the stiffer fibril."""
    rig = _open(sensors=QUIET, model_error=0.2, fibril=LinearFibrilParams(ke_m_per_n_s=0.0))
    for _ in range(5000):
        rig.command(12e-6)
    kf = 0.33 * 1.2
    assert rig.true_force_n == pytest.approx(5.0 * kf / (5.0 + kf) * 2e-6, rel=1e-9)


def test_read_before_open_fails() -> None:
    with pytest.raises(RuntimeError):
        SimulatedRig().read()
