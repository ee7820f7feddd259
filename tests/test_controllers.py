"""PI with anti-windup (eq. 10) and the three controllers of the paper (eq. 4–10)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from app.loop.tick import ClosedLoop, StrainReference, run_offline
from app.simulation import StepExperiment, simulate
from app.loop import Ring
from controller import ControllerDesignError, ControllerKind, ControllerSettings, Hold, Program, build_controller
from controller.laws import estimator_tf, feedforward_tf
from controller.pi import PI
from hardware import RigLimits
from hardware.sim import LinearFibrilParams, SensorParams, SimulatedRig, TwinParams

TS = 1e-3
WIDE = (-1.0, 1.0)


def test_pi_is_backward_euler_kp_plus_ki_over_s() -> None:
    pi = PI(kp=0.1, ki=4.0, period_s=TS)
    errors = [1.0, 0.5, -0.25, 2.0]
    out = [pi.step(e, *WIDE) for e in errors]
    # u[k] = Kp e[k] + Ki Ts Σ_{j≤k} e[j]
    expected = [0.1 * e + 4.0 * TS * s for e, s in zip(errors, np.cumsum(errors))]
    np.testing.assert_allclose(out, expected, rtol=1e-14)


def test_pi_integrator_does_not_wind_up_while_saturated() -> None:
    pi = PI(kp=0.1, ki=4.0, period_s=TS)
    hi = 1e-6
    out = [pi.step(1e-6, -hi, hi) for _ in range(10_000)]  # 10 s pushing against the limit
    assert max(out) == hi and out[-1] == hi
    # The integrator stops where the output met the limit instead of growing to Ki·Ts·e·n = 40 µm.
    assert hi - 0.1e-6 - 4e-9 <= pi.integral <= hi
    # Released: the first tick of a reversed error already leaves the limit.
    assert pi.step(-1e-6, -hi, hi) < hi
    assert pi.step(-1e-6, -hi, hi) < hi - 0.1e-6


def test_pi_integrates_back_from_the_limit() -> None:
    """While clamped, an error pulling back into the range is still integrated."""
    pi = PI(kp=0.0, ki=1.0, period_s=1.0)
    pi.reset(5.0)
    assert pi.step(-1.0, -2.0, 2.0) == 2.0  # 4 is still above the limit
    assert pi.integral == 4.0


def _linear_twin(**kw: object) -> TwinParams:
    quiet = SensorParams(force_noise_n=0.0, force_lsb_n=0.0, position_noise_m=0.0, position_lsb_m=0.0)
    return TwinParams(sensors=quiet, fibril=LinearFibrilParams(ke_m_per_n_s=0.0), **kw)  # type: ignore[arg-type]


def test_closed_loop_leaves_the_travel_limit_at_once_when_released() -> None:
    """FB only asks for 2 µN with 1 µm of travel (0.3 µN reachable) for 2 s, then for 0.2 µN.

    A wound-up integrator would hold K_i·Δf·2 s ≈ 14 µm of excess and keep the piezo on the limit
    for tens of seconds; with anti-windup the command leaves the limit on the first ticks and the
    force error then decays at the PI's own rate.
    """
    twin = _linear_twin(limits=RigLimits(x_max_m=11e-6))  # slack at 10 µm: 1 µm of travel
    rig = SimulatedRig(twin)
    rig.open()
    ctrl = build_controller(ControllerSettings(kind=ControllerKind.FB), TS, 0.0, 11e-6)
    program = Program([Hold(2e-6, 2.0, "beyond travel"), Hold(0.2e-6, 2.0, "reachable")])
    loop = ClosedLoop(rig, ctrl, program, Ring(4000), StrainReference(50e-6, 5.0))
    rows = run_offline(loop)
    t, f, x_cmd = rows[:, 1], rows[:, 3], rows[:, 4]
    assert np.max(x_cmd) == 11e-6
    assert np.all(x_cmd[(t > 0.5) & (t < 2.0)] == 11e-6)  # saturated
    release = int(round(2.0 / TS))
    assert ctrl.pi.integral < 1e-6  # never more than the travel above the reference
    assert np.all(x_cmd[release + 2:] < 11e-6)  # off the limit within two ticks
    e_release = abs(f[release] - 0.2e-6)
    assert e_release > 0.05e-6
    assert abs(f[-1] - 0.2e-6) < 0.2 * e_release


def _ctrl(kind: ControllerKind):  # type: ignore[no-untyped-def]
    return build_controller(ControllerSettings(kind=kind), TS, 0.0, 100e-6)


def _inputs(n: int = 400) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    f_cmd = 0.2e-6 + 0.5e-6 * (np.arange(n) >= 50)
    f_res = 0.2e-6 + 0.4e-6 * rng.random(n)
    x_res = 20e-6 + 2e-6 * rng.random(n)
    return f_cmd, f_res, x_res


def test_fb_only_is_the_pi_alone() -> None:
    c = _ctrl(ControllerKind.FB)
    c.reset(20e-6, 0.2e-6)
    ref = PI(0.1, 4.0, TS)
    for fc, fr, xr in zip(*_inputs()):
        u = c.step(float(fc), float(fr), float(xr))
        assert u == pytest.approx(20e-6 + ref.step(float(fc - fr), -1.0, 1.0), rel=1e-14)
        assert c.x_ff == 0.0 and c.f_cmp == 0.0


def _dlsim(tf: tuple[list[float], list[float]], u: np.ndarray) -> np.ndarray:
    _, y = signal.dlsim(signal.cont2discrete(tf, TS, method="zoh"), u)
    return np.ravel(y)


def test_two_dof_adds_the_feedforward_of_the_command_deviation() -> None:
    c = _ctrl(ControllerKind.TWO_DOF)
    c.reset(20e-6, 0.2e-6)
    f_cmd, f_res, x_res = _inputs()
    x_ff = _dlsim(feedforward_tf(c.settings.nominal), f_cmd - 0.2e-6)
    ref = PI(0.1, 4.0, TS)
    for k in range(len(f_cmd)):
        u = c.step(float(f_cmd[k]), float(f_res[k]), float(x_res[k]))
        assert c.x_ff == pytest.approx(x_ff[k], rel=1e-9, abs=1e-20)
        assert c.f_cmp == 0.0
        assert u == pytest.approx(20e-6 + x_ff[k] + ref.step(float(f_cmd[k] - f_res[k]), -1.0, 1.0), rel=1e-9)


def test_mec_compensation_is_estimate_minus_measured_deviation() -> None:
    """f_cmp = f_hat − (f − f0) (eq. 8), f_hat = K_c/(1 + K_c G_f) (x_p − x_p0) (eq. 9), fed into the FF."""
    c = _ctrl(ControllerKind.TWO_DOF_MEC)
    c.reset(20e-6, 0.2e-6)
    f_cmd, f_res, x_res = _inputs()
    # Eq. 9 as the law runs it: the exact inverse of the ZOH feed-forward (num and den swapped).
    num_d, den_d, _ = signal.cont2discrete(feedforward_tf(c.settings.nominal), TS, method="zoh")
    _, f_hat_col = signal.dlsim((den_d, np.ravel(num_d), TS), x_res - 20e-6)
    f_hat = np.ravel(f_hat_col)
    f_cmp = f_hat - (f_res - 0.2e-6)
    x_ff = _dlsim(feedforward_tf(c.settings.nominal), f_cmd - 0.2e-6 + f_cmp)
    for k in range(len(f_cmd)):
        c.step(float(f_cmd[k]), float(f_res[k]), float(x_res[k]))
        assert c.f_hat == pytest.approx(f_hat[k], rel=1e-9, abs=1e-20)
        assert c.f_cmp == pytest.approx(f_cmp[k], rel=1e-8, abs=1e-20)
        assert c.x_ff == pytest.approx(x_ff[k], rel=1e-8, abs=1e-20)


@pytest.mark.parametrize("kind", list(ControllerKind))
def test_at_rest_on_its_reference_the_command_stays_put(kind: ControllerKind) -> None:
    c = _ctrl(kind)
    c.reset(37e-6, 1.5e-6)
    for _ in range(100):
        assert c.step(1.5e-6, 1.5e-6, 37e-6) == 37e-6


@pytest.mark.parametrize("kind", list(ControllerKind))
def test_command_is_always_within_the_travel(kind: ControllerKind) -> None:
    c = build_controller(ControllerSettings(kind=kind), TS, 5e-6, 15e-6)
    c.reset(10e-6, 0.0)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        u = c.step(float(rng.normal(0, 5e-6)), float(rng.normal(0, 5e-6)), float(rng.uniform(0, 30e-6)))
        assert 5e-6 <= u <= 15e-6


def test_controller_rejects_an_empty_range() -> None:
    with pytest.raises(ValueError):
        build_controller(ControllerSettings(), TS, 1e-6, 1e-6)


def test_simulated_fb_has_no_ff_and_no_compensation_columns() -> None:
    res = simulate(StepExperiment(controller=ControllerKind.FB, duration_s=0.5, step_at_s=0.2))
    assert np.all(res.column("x_ff_m") == 0.0) and np.all(res.column("f_cmp_n") == 0.0)
    res2 = simulate(StepExperiment(controller=ControllerKind.TWO_DOF, duration_s=0.5, step_at_s=0.2))
    assert np.any(res2.column("x_ff_m") != 0.0) and np.all(res2.column("f_cmp_n") == 0.0)


@pytest.mark.parametrize("nominal", [
    {}, {"kc_n_per_m": 50.0}, {"kc_n_per_m": 1000.0}, {"df_ns_per_m": 1e-6}, {"mf_kg": 1e-9}, {"mf_kg": 1.0},
])
def test_mec_is_refused_exactly_when_its_estimator_would_diverge(nominal: dict[str, float]) -> None:
    """The MEC's estimator inverts the ZOH feed-forward, so its poles are that filter's zeros: outside the unit circle, refused."""
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF_MEC, nominal=nominal)  # type: ignore[arg-type]
    num, den = feedforward_tf(settings.nominal)
    numd, _, _ = signal.cont2discrete((num, den), TS, method="zoh")  # transfer-function form, not our realisation
    diverges = float(np.max(np.abs(np.roots(np.ravel(numd))))) > 1.0
    if diverges:
        with pytest.raises(ControllerDesignError, match="estimator .* unstable"):
            build_controller(settings, TS, *WIDE)
        fb = build_controller(settings.model_copy(update={"kind": ControllerKind.FB}), TS, *WIDE)
        assert fb.kind is ControllerKind.FB  # feedback alone does not use the nominal model's filters
    else:
        ctrl = build_controller(settings, TS, *WIDE)
        ctrl.reset(0.0, 0.0)
        xs = [ctrl.step(1e-6, 0.0, 1e-7) for _ in range(2000)]  # 2 s of a 1 µN error at a 0.1 µm position
        # The PI integrates the error (the command peaks at ≈ 11 µm); a diverging estimator (|z| ≥ 1.004 grows ×1600
        # in 2000 ticks) would carry the command out of the piezo's 100 µm travel.
        assert np.max(np.abs(xs)) < 20e-6


def test_a_nominal_model_without_finite_filters_is_refused() -> None:
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF, nominal={"mf_kg": 5e-324})  # type: ignore[arg-type]
    with pytest.raises(ControllerDesignError, match="not finite"):
        build_controller(settings, TS, *WIDE)
