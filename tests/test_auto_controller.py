"""The robust controller `auto`: identification, loop poles, predicted against simulated steps, admission, creep hold.

Truths come from outside the controller: the twin's own geometry and modulus (k_f = E·A/L0 in
series with K_c), python-control's interconnection of the loop's transfer functions, and the
realistic twin's simulated response.
"""

from __future__ import annotations

import itertools
import math

import control
import numpy as np
import pytest

from app.loop.tick import ClosedLoop, StrainReference, run_offline
from app.control_plan import plan_controller, prior_settings
from app.simulation import fibril_experiment, fibril_twin, simulate, strain_step_force_n, toe_end_force_n
from app.loop import COL, Ring
from controller import ControllerKind, ControllerSettings, build_controller, creep
from controller.prediction import admit, auto_loop_matrix, predict
from controller.robust import piezo_wn, series_stiffness
from controller.stability import fibril_stiffness_n_per_m, kelvin_voigt_compliance, sample_nominal
from hardware.sim import SimulatedRig

T = 1e-3
CORNERS = list(itertools.product((50e-9, 500e-9), (10e-6, 1000e-6), (30e6, 3000e6), (0.5, 50.0)))


def _auto_run(d: float, length: float, e: float, kc: float, noise: bool = False):  # type: ignore[no-untyped-def]
    return simulate(fibril_experiment(ControllerKind.AUTO, fibril_twin(d, length, e, kc, noise=noise),
                                      step_at_s=0.5, duration_s=0.7, engine="python"))


@pytest.mark.parametrize(("d", "length", "e", "kc"), CORNERS)
def test_identification_recovers_series_and_fibril_stiffness_at_the_grid_corners(d: float, length: float, e: float, kc: float) -> None:
    res = _auto_run(d, length, e, kc)
    assert res.controller_report is not None
    ident = res.controller_report["identification"]
    kf_true = fibril_stiffness_n_per_m(d, length, e)  # the tangent at the end of the toe is E_lin
    ks_true = series_stiffness(kc, kf_true)
    assert ident["trusted"], ident["reason"]
    assert ident["series_stiffness_n_per_m"] == pytest.approx(ks_true, rel=0.05)
    if ident["fibril_stiffness_n_per_m"] is not None:
        assert ident["fibril_stiffness_n_per_m"] == pytest.approx(kf_true, rel=0.05)
    else:  # a fibril far stiffer than the cantilever: only a lower bound, and it must hold
        assert ident["fibril_stiffness_min_n_per_m"] <= kf_true
    assert ident["piezo_bandwidth_hz"] == pytest.approx(150.0, rel=0.05)
    # The probe stays inside its budget: 10 % of the force at the probe.
    assert ident["probe_force_peak_n"] <= 0.1 * ident["force_at_probe_n"] * 1.0001


def test_a_probe_lost_in_the_noise_is_not_trusted_and_says_why() -> None:
    # 50 nm × 1 mm at 30 MPa holds 0.7 nN at the end of its toe: 10 % of it is far below 3 nN of noise.
    res = _auto_run(50e-9, 1000e-6, 30e6, 5.0, noise=True)
    ident = res.controller_report["identification"]  # type: ignore[index]
    assert not ident["trusted"]
    assert "noise" in ident["reason"] or "resolution" in ident["reason"]
    assert res.controller_report["phase"].startswith("prior")  # type: ignore[index]


def _python_control_poles(gamma: float, tun, bw: float = 150.0, zeta: float = 0.7) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Closed-loop poles of auto's feedback from the loop's transfer functions, interconnected by python-control."""
    wn = piezo_wn(bw, zeta)
    piezo = control.c2d(control.tf([wn * wn], [1.0, 2 * zeta * wn, wn * wn]), T, method="zoh")
    alpha = math.exp(-2 * math.pi * tun.q_bandwidth_hz * T)
    z = control.tf([1.0, 0.0], [1.0], T)
    q_filter = (1 - alpha) * z / (z - alpha)
    pi = tun.kp + tun.ki_per_s * T * z / (z - 1)
    # u = Q·(k̂ q − f)/k̂ − PI·f/k̂ with f = γ k̂ q: a positive feedback of K on the piezo.
    k = (1 - gamma) * q_filter - gamma * pi
    return np.asarray(control.poles(control.feedback(piezo, k, sign=1)))


@pytest.mark.parametrize("gamma", [0.3, 0.5, 1.0, 2.0, 3.0])
def test_auto_loop_poles_from_python_control_are_inside_the_unit_circle_and_match(gamma: float) -> None:
    tun = ControllerSettings().auto
    ours = np.linalg.eigvals(auto_loop_matrix(tun, gamma, T))
    theirs = _python_control_poles(gamma, tun)
    assert np.max(np.abs(theirs)) < 1.0 and np.max(np.abs(ours)) < 1.0
    # Every pole of the interconnection is one of ours; at γ = 1 the Q filter is cut out of the loop, and
    # python-control's minimal realisation drops its pole, which stays ours at exp(−2π f_Q T).
    for p in theirs:
        assert np.min(np.abs(ours - p)) < 1e-6
    extra = len(ours) - len(theirs)
    alpha = math.exp(-2 * math.pi * tun.q_bandwidth_hz * T)
    assert extra == (1 if gamma == 1.0 else 0)
    if extra:
        assert np.min(np.abs(ours - alpha)) < 1e-9


@pytest.mark.parametrize(("d", "length", "e", "kc"), [(200e-9, 50e-6, 300e6, 5.0), (500e-9, 10e-6, 3000e6, 0.5),
                                                       (50e-9, 300e-6, 30e6, 50.0)])
def test_predicted_step_matches_the_simulated_one_on_the_realistic_twin(d: float, length: float, e: float, kc: float) -> None:
    """Prediction (linear spring) against the realistic twin (toe, creep), noise-free: overshoot within 1 point, settling within 5 ms."""
    res = _auto_run(d, length, e, kc)
    ks = res.controller_report["series_stiffness_in_use_n_per_m"]  # type: ignore[index]
    settings = prior_settings(ControllerSettings(), d, length, kc)
    settings = settings.model_copy(update={"nominal": sample_nominal(d, length, 3000e6, kc_n_per_m=kc)})
    kf_true = fibril_stiffness_n_per_m(d, length, e)
    # predict() runs the identified loop on its own nominal: put the true series spring at the ratio γ
    # to it that the run had to the stiffness it used (K_c = inf: the spring is the whole series).
    gamma = series_stiffness(kc, kf_true) / ks
    nominal = series_stiffness(settings.nominal.kc_n_per_m, settings.nominal.kf_n_per_m)
    pred = predict(settings, gamma * nominal, math.inf, T, identified=True)
    m = res.metrics
    assert m.overshoot_pct is not None and pred.overshoot_pct is not None
    assert abs(m.overshoot_pct - pred.overshoot_pct) <= 1.0
    assert m.settling_time_s is not None and pred.settling_time_s is not None
    assert abs(m.settling_time_s - pred.settling_time_s) <= 0.005


def test_predicted_mec_overshoot_matches_the_simulated_one() -> None:
    """The paper's MEC with the sample's nominal on the default fibril: the prediction sees the 50 % overshoot the twin shows."""
    d, length, kc = 200e-9, 50e-6, 5.0
    exp = fibril_experiment(ControllerKind.TWO_DOF_MEC, fibril_twin(d, length, 300e6, kc, noise=False), nominal="sample",
                            step_at_s=0.5, duration_s=1.0, engine="python")
    sim = simulate(exp).metrics.overshoot_pct
    pred = predict(exp.controller_settings(), fibril_stiffness_n_per_m(d, length, 300e6), kc, T).overshoot_pct
    assert sim is not None and pred is not None and sim > 30
    assert abs(sim - pred) <= 5.0


def test_admission_refuses_exactly_what_its_predictions_fail() -> None:
    d, length, kc = 200e-9, 50e-6, 5.0
    lo, hi = fibril_stiffness_n_per_m(d, length, 30e6), fibril_stiffness_n_per_m(d, length, 3000e6)
    cases = {
        ControllerKind.FB: ControllerSettings(kind=ControllerKind.FB, nominal=sample_nominal(d, length, 300e6, kc_n_per_m=kc)),
        ControllerKind.TWO_DOF: ControllerSettings(kind=ControllerKind.TWO_DOF, nominal=sample_nominal(d, length, 300e6, kc_n_per_m=kc)),
        ControllerKind.TWO_DOF_MEC: ControllerSettings(kind=ControllerKind.TWO_DOF_MEC,
                                                       nominal=sample_nominal(d, length, 300e6, kc_n_per_m=kc)),
        ControllerKind.AUTO: prior_settings(ControllerSettings(), d, length, kc),
    }
    for kind, st in cases.items():
        a = admit(st, lo, hi, kc, T)
        preds = a.predictions + a.identified_predictions
        fails = any(not p.stable for p in preds) or any((p.overshoot_pct or 0.0) > 10.0 for p in preds)
        assert a.admitted is (not fails), (kind, a.message)
        if not a.admitted:
            assert "auto" in a.message
    assert admit(cases[ControllerKind.AUTO], lo, hi, kc, T).admitted
    assert not admit(cases[ControllerKind.TWO_DOF_MEC], lo, hi, kc, T).admitted
    # On the calibrated K_c: the same FB nominal with a much stiffer true cantilever is judged on that cantilever.
    soft = admit(cases[ControllerKind.FB], lo, hi, 50.0, T)
    assert soft.predictions[-1].series_stiffness_n_per_m == pytest.approx(series_stiffness(50.0, hi))


def test_on_the_papers_twin_auto_is_predicted_unstable_and_the_papers_controllers_stable() -> None:
    """The paper's Kelvin–Voigt fibril has its damper in parallel: stiff as the cantilever above a few Hz."""
    kv = kelvin_voigt_compliance(0.33, 0.05, 1e-5)
    auto = admit(ControllerSettings(), 0.33, 0.33, 5.0, T, overshoot_limit_pct=math.inf, fibril=kv)
    assert not auto.admitted and "unstable" in auto.message
    for kind in (ControllerKind.FB, ControllerKind.TWO_DOF, ControllerKind.TWO_DOF_MEC):
        assert admit(ControllerSettings(kind=kind), 0.33, 0.33, 5.0, T, overshoot_limit_pct=math.inf, fibril=kv).admitted
    # Its 2-DOF and MEC spike the step by 13–14 % on that plant (the feed-forward ignores the piezo).
    mec = predict(ControllerSettings(kind=ControllerKind.TWO_DOF_MEC), kv, 5.0, T)
    assert mec.overshoot_pct is not None and 10.0 < mec.overshoot_pct < 20.0


def test_a_step_with_the_piezo_aware_feed_forward_puts_no_spike_on_the_fibril() -> None:
    """Raw force never passes the command by more than the band; without the command shaping the piezo's own overshoot shows."""
    twin = fibril_twin(200e-9, 50e-6, 300e6, 5.0, noise=False)
    shaped = simulate(fibril_experiment(ControllerKind.AUTO, twin, step_at_s=0.5, duration_s=0.7, engine="python")).metrics
    assert shaped.overshoot_n is not None and shaped.overshoot_n <= shaped.settling_band_n
    assert shaped.overshoot_pct is not None and shaped.overshoot_pct < 1.0
    exp = fibril_experiment(ControllerKind.AUTO, twin, step_at_s=0.5, duration_s=0.7, engine="python")
    raw = exp.settings.model_copy(update={"auto": exp.settings.auto.model_copy(update={"shaping_time_s": 0.0})})
    unshaped = simulate(exp.model_copy(update={"settings": raw})).metrics
    assert unshaped.overshoot_pct is not None and unshaped.overshoot_pct > 2 * shaped.overshoot_pct + 1.0


@pytest.mark.parametrize("noise", [False, True])
def test_creep_at_half_the_yield_stress_holds_its_force_from_30_ms_after_the_load(noise: bool) -> None:
    twin = fibril_twin(200e-9, 50e-6, 300e6, 5.0, noise=noise)
    fib = twin.realistic
    assert fib.yield_stress_pa is not None
    hold = 0.5 * fib.yield_stress_pa * fib.area_m2
    preload = toe_end_force_n(twin)
    ramp_s, preload_s, hold_s = 0.005, 1.0, 2.0
    program = creep(preload, preload_s, hold, ramp_s, hold_s)
    rig = SimulatedRig(twin)
    rig.open()
    assert rig.plant is not None
    rig.plant.reset(rig.plant.rest_position_m(preload))  # type: ignore[attr-defined]
    settings = plan_controller(ControllerSettings(), fib.diameter_m, fib.length_m, twin.kc_n_per_m, program)
    ctrl = build_controller(settings, T, twin.limits.x_min_m, twin.limits.x_max_m)
    n = int(round(program.duration_s / T))
    rows = run_offline(ClosedLoop(rig, ctrl, program, Ring(n), StrainReference(fib.length_m, twin.kc_n_per_m)))
    t, f = rows[:, COL["t_s"]], rows[:, COL["f_n"]]
    band = max(0.05 * (hold - preload), 3 * twin.sensors.force_noise_n)
    after = t >= preload_s + ramp_s + 0.030
    assert np.max(np.abs(f[after] - hold)) <= band
    assert ctrl.phase.startswith("identified")  # type: ignore[union-attr]


def test_a_step_on_the_strain_step_default_is_two_percent() -> None:
    twin = fibril_twin(100e-9, 100e-6, 300e6, 5.0)
    assert strain_step_force_n(twin, 0.02) == pytest.approx(300e6 * math.pi * (50e-9) ** 2 * 0.02)
