"""Creep analysis: exact synthetic records, then J(t) and the Prony fit recovered from the twin's known fibril."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.analysis import ANALYSIS_VERSION, AnalysisError, CreepTiming, analyze_creep
from app.analysis.creep import burgers_compliance, prony_compliance, sls_compliance
from app.loop import Ring
from app.loop.tick import ClosedLoop, StrainReference, column, run_offline
from controller import ControllerKind, ControllerSettings, PIGains, build_controller, creep, step
from fibril_runs import NO_NOISE, Run, run_program
from hardware.sim import LinearFibrilParams, RealisticFibrilParams, SensorParams, SimulatedRig, TwinParams
from hardware.sim.fibril_analytic import creep_compliance_per_pa

D, L0, KC = 200e-9, 50e-6, 5.0
AREA = math.pi * D ** 2 / 4
HOLD_N = 0.6e-6  # 19 MPa on d = 200 nm


def _synthetic(compliance, hold_s: float = 300.0, ramp_s: float = 0.01):  # type: ignore[no-untyped-def]
    """A creep record from zero preload whose strain is exactly σ0·J(t − t_mid) during the hold.

    The fits see bin means of J over log-spaced bins, which differ from J at the mean time by
    ~J″·var(t)/2: a few 1e-5 of J, so "exact" recovery here means to 1e-3.
    """
    program = creep(0.0, 0.5, HOLD_N, ramp_s, hold_s)
    t = np.arange(int(round(program.duration_s / 1e-3))) * 1e-3
    sigma = HOLD_N / AREA
    t_mid = 0.5 + ramp_s / 2
    f = program.values(t)
    strain = np.where(t >= 0.5 + ramp_s, sigma * compliance(np.maximum(t - t_mid, 0.0)), 0.0)
    x = 10e-6 + strain * L0 + f / KC
    return t, f, x, program, sigma


def test_prony_fit_recovers_an_exact_prony_series() -> None:
    taus = (0.1, 1.0, 10.0, 100.0)
    units = (2e-10, 1.5e-10, 3e-10, 5e-10)
    j0, eta = 3.3e-9, 2e12

    def compliance(tt: np.ndarray) -> np.ndarray:
        return prony_compliance(tt, j0, units, taus, eta)

    t, f, x, program, sigma = _synthetic(compliance)
    res = analyze_creep(t, f, x, program, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    assert res.stress_pa == pytest.approx(sigma, rel=1e-12)
    assert set(res.compliance_at) == {"0.1", "1", "10", "100"}
    for key, value in res.compliance_at.items():
        assert value == pytest.approx(float(compliance(np.array(float(key)))), rel=1e-6)
    pr = res.prony
    assert pr is not None and pr.tau_s == taus
    assert pr.j0_per_pa == pytest.approx(j0, rel=1e-3)
    for got, want in zip(pr.compliance_per_pa, units):
        assert got == pytest.approx(want, rel=5e-3)
    assert pr.flow_viscosity_pa_s == pytest.approx(eta, rel=0.01)
    assert pr.r2 > 1 - 1e-6
    # Creep rate over the last 30 % of the hold: slope of σ0 J(t) there.
    t_rate = np.linspace(0.7 * 300, 300, 1000)
    want_rate = np.polyfit(t_rate, sigma * compliance(t_rate), 1)[0]
    assert res.creep_rate_per_s == pytest.approx(want_rate, rel=1e-3)


def test_sls_and_burgers_fits_recover_their_own_models() -> None:
    j0, j1, tau = 3e-9, 1e-9, 2.0
    t, f, x, program, _ = _synthetic(lambda tt: sls_compliance(tt, j0, j1, tau), hold_s=60.0)
    sls = analyze_creep(t, f, x, program, diameter_m=D, length_m=L0, kc_n_per_m=KC).sls
    assert sls is not None and sls.r2 > 1 - 1e-6
    assert sls.parameters["e1_pa"] == pytest.approx(1 / j0, rel=1e-3)
    assert sls.parameters["e2_pa"] == pytest.approx(1 / j1, rel=1e-3)
    assert sls.parameters["tau_s"] == pytest.approx(tau, rel=1e-3)

    j0, flow, j2, tau2 = 3e-9, 1e-12, 8e-10, 5.0
    t, f, x, program, _ = _synthetic(lambda tt: burgers_compliance(tt, j0, flow, j2, tau2), hold_s=100.0)
    res = analyze_creep(t, f, x, program, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    b = res.burgers
    assert b is not None and b.r2 > 1 - 1e-6
    assert b.parameters["e1_pa"] == pytest.approx(1 / j0, rel=1e-3)
    assert b.parameters["eta1_pa_s"] == pytest.approx(1 / flow, rel=5e-3)  # flow is 3 % of J here
    assert b.parameters["e2_pa"] == pytest.approx(1 / j2, rel=1e-3)
    assert b.parameters["tau2_s"] == pytest.approx(tau2, rel=1e-3)
    assert b.parameters["eta2_pa_s"] == pytest.approx(tau2 / j2, rel=2e-3)
    # An SLS cannot follow the flow: worse fit than the Burgers model.
    assert res.sls is not None and res.sls.r2 < b.r2


def test_timing_comes_from_the_program() -> None:
    tm = CreepTiming.from_program(creep(0.05e-6, 2.0, 0.6e-6, 0.01, 30.0, recovery_s=20.0, release_s=0.02))
    assert (tm.load_start_s, tm.load_end_s, tm.hold_end_s) == (2.0, 2.01, 32.01)
    assert tm.release_end_s == pytest.approx(32.03) and tm.recovery_end_s == pytest.approx(52.03)
    assert tm.time_origin_s == pytest.approx(2.005)
    tm = CreepTiming.from_program(creep(0.0, 1.0, 0.6e-6, 0.01, 30.0))
    assert tm.release_end_s is None and tm.recovery_end_s is None
    tm = CreepTiming.from_program(step(0.5e-6, 0.5e-6, 2.0, 10.0))  # an instant load
    assert tm.load_start_s == tm.load_end_s == 2.0 and tm.hold_n == 1.0e-6
    with pytest.raises(AnalysisError):
        CreepTiming.from_program(creep(0.6e-6, 1.0, 0.6e-6, 0.01, 30.0))


def test_short_records_are_refused() -> None:
    t, f, x, program, _ = _synthetic(lambda tt: np.full_like(tt, 3e-9), hold_s=10.0)
    with pytest.raises(AnalysisError):
        analyze_creep(t[: t.size // 2], f[: t.size // 2], x[: t.size // 2], program, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    with pytest.raises(AnalysisError):
        analyze_creep(t, f, x[:-1], program, diameter_m=D, length_m=L0, kc_n_per_m=KC)


# -- on the twin: a linear viscoelastic fibril, J(t) = 1/E_lin + Σ J_i (1 − e^{−t/τ_i}) + t/η_M --------

FIBRIL = RealisticFibrilParams().linear_viscoelastic()


@pytest.fixture(scope="module")
def long_creep() -> tuple[Run, object]:
    program = creep(0.0, 0.5, HOLD_N, 0.01, 300.0)
    return run_program(program, FIBRIL), program


def _analyze(run: Run, program) -> object:  # type: ignore[no-untyped-def]
    return analyze_creep(run.t_s, run.f_n, run.x_p_m, program, diameter_m=D, length_m=L0, kc_n_per_m=KC)


def test_twin_creep_recovers_the_analytic_compliance(long_creep) -> None:  # type: ignore[no-untyped-def]
    run, program = long_creep
    res = _analyze(run, program)
    assert set(res.compliance_at) == {"0.1", "1", "10", "100"}
    for key, value in res.compliance_at.items():
        assert value == pytest.approx(float(creep_compliance_per_pa(FIBRIL, float(key))), rel=0.01), key
    # The whole resampled curve, not only the decade points.
    want = creep_compliance_per_pa(FIBRIL, np.array(res.resampled_t_s))
    assert np.max(np.abs(np.array(res.resampled_compliance_per_pa) / want - 1)) < 0.01
    json.dumps(res.as_dict())
    assert res.as_dict()["analysis_version"] == ANALYSIS_VERSION


def test_twin_creep_prony_fit_recovers_the_model_parameters(long_creep) -> None:  # type: ignore[no-untyped-def]
    run, program = long_creep
    res = _analyze(run, program)
    pr = res.prony
    assert pr is not None and pr.tau_s == FIBRIL.prony_tau_s
    e = FIBRIL.modulus_lin_pa
    # Stated tolerances: J0 within 1 %, the 0.1 s unit within 10 % (the first 50 ms of the hold show
    # the load ramp and the controller), the 1, 10 and 100 s units within 3 %, η_M within 5 %.
    assert pr.j0_per_pa * e == pytest.approx(1.0, rel=0.01)
    want = FIBRIL.prony_compliances_per_pa()
    assert pr.compliance_per_pa[0] == pytest.approx(want[0], rel=0.10)
    for got, w in zip(pr.compliance_per_pa[1:], want[1:]):
        assert got == pytest.approx(w, rel=0.03)
    assert pr.flow_viscosity_pa_s == pytest.approx(FIBRIL.flow_viscosity_pa_s, rel=0.05)
    # One unit per decade follows the four-unit fibril; one exponential (SLS) does not.
    assert res.sls is not None and res.burgers is not None
    assert pr.r2 > 0.9999 > res.burgers.r2 >= res.sls.r2
    # Steady creep rate at the end of the hold against the model's slope there.
    t_rate = np.linspace(0.7 * 300, 300, 1000)
    want_rate = np.polyfit(t_rate, res.stress_pa * creep_compliance_per_pa(FIBRIL, t_rate), 1)[0]
    assert res.creep_rate_per_s == pytest.approx(want_rate, rel=0.02)


def test_twin_creep_with_realistic_noise_recovers_the_compliance() -> None:
    program = creep(0.0, 0.5, HOLD_N, 0.01, 120.0)
    run = run_program(program, FIBRIL, sensors=SensorParams(), seed=1)
    res = _analyze(run, program)
    assert set(res.compliance_at) == {"0.1", "1", "10", "100"}
    for key, value in res.compliance_at.items():
        assert value == pytest.approx(float(creep_compliance_per_pa(FIBRIL, float(key))), rel=0.01), key
    assert res.stress_pa == pytest.approx(HOLD_N / AREA, rel=0.005)


def test_twin_recovery_splits_recovered_and_permanent_strain() -> None:
    # Preload 1 MPa for 2 s, 19 MPa for 20 s, back to the preload for 30 s. The fibril is linear, so the
    # strain is the superposition of the stress steps (at 0, the load midpoint, the release midpoint).
    pre_n, hold_s, rec_s, ramp_s = 0.0314e-6, 20.0, 30.0, 0.01
    program = creep(pre_n, 2.0, HOLD_N, ramp_s, hold_s, recovery_s=rec_s, release_s=ramp_s)
    run = run_program(program, FIBRIL)
    res = _analyze(run, program)
    assert res.recovery is not None
    s_pre, d_s = pre_n / AREA, (HOLD_N - pre_n) / AREA
    t_load, t_rel = 2.0 + ramp_s / 2, 2.0 + ramp_s + hold_s + ramp_s / 2

    def j(tt: float) -> float:
        return float(creep_compliance_per_pa(FIBRIL, max(tt, 0.0))) if tt > 0 else 0.0

    def strain(tt: float) -> float:
        return s_pre * j(tt) + d_s * j(tt - t_load) - d_s * j(tt - t_rel)

    ref = float(np.mean([strain(tt) for tt in np.arange(1.0, 2.0, 1e-3)]))
    hold_end, rec_end = 2.0 + ramp_s + hold_s, program.duration_s
    scale = d_s * j(hold_s)
    assert res.strain_at_hold_end == pytest.approx(strain(hold_end) - ref, abs=0.01 * scale)
    assert res.recovery.permanent_strain == pytest.approx(strain(rec_end) - ref, abs=0.01 * scale)
    assert res.recovery.recovered_strain == pytest.approx(strain(hold_end) - strain(rec_end), abs=0.01 * scale)
    # Most of it comes back; flow and the 100 s unit leave a residue.
    assert 0.9 < res.recovery.recovered_fraction < 0.99


def test_recovery_at_zero_force_is_not_reported() -> None:
    # Unloaded to zero the fibril may hang slack (the controller then drives the piezo anywhere).
    program = creep(0.0, 0.5, HOLD_N, 0.01, 5.0, recovery_s=5.0)
    t = np.arange(int(round(program.duration_s / 1e-3))) * 1e-3
    f = program.values(t)
    x = 10e-6 + f / AREA / 3e8 * L0 + f / KC
    res = analyze_creep(t, f, x, program, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    assert res.recovery is None and any("zero force" in w for w in res.warnings)


# -- after a preload: the increment's J(t), the preload's continuing creep subtracted -------------------------

PRELOAD_N, LOAD_N = 0.1e-6, 1.0e-6


def _paper_increment_compliance(t: np.ndarray) -> np.ndarray:
    """J(t) [1/Pa] of the paper's fibril (M x'' + D x' + K x = F, plastic x_ext' = K_e F) for a force step at 0.

    Elongation per force: (1/K)(1 − (s₂e^{s₁t} − s₁e^{s₂t})/(s₂ − s₁)) + K_e t, s₁,₂ the roots of M s² + D s + K
    (both real for Table 1's values); J = that × A/L0.
    """
    fib = LinearFibrilParams()
    m, d, k, ke = fib.mf_kg, fib.df_ns_per_m, fib.kf_n_per_m, fib.ke_m_per_n_s
    root = math.sqrt(d * d - 4 * m * k)
    s1, s2 = (-d + root) / (2 * m), (-d - root) / (2 * m)
    per_n = (1 - (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s2 - s1)) / k + ke * t
    return per_n * AREA / L0


@pytest.fixture(scope="module")
def paper_preloaded() -> tuple[np.ndarray, np.ndarray, np.ndarray, object]:
    """0.1 µN for 1 s, then 1.0 µN for 30 s on the paper twin, held by 2-DOF with a stiff integral (the paper's
    K_i = 4 m/(N·s) lets the plastic flow pull the force 8 % low over the hold; 200 keeps it within 0.2 %)."""
    program = creep(PRELOAD_N, 1.0, LOAD_N, 0.005, 30.0)
    rig = SimulatedRig(TwinParams(sensors=NO_NOISE))
    rig.open()
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF, gains=PIGains(kp_m_per_n=0.1, ki_m_per_n_s=200.0))
    ctrl = build_controller(settings, rig.period_s, rig.limits.x_min_m, rig.limits.x_max_m)
    n = int(round(program.duration_s / rig.period_s))
    rows = run_offline(ClosedLoop(rig, ctrl, program, Ring(n + 1), StrainReference(L0, KC)))
    return column(rows, "t_s"), column(rows, "f_n"), column(rows, "x_p_m"), program


def _worst(res, truth) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    t = np.asarray(res.resampled_t_s)
    err = np.asarray(res.resampled_compliance_per_pa) / truth(t) - 1
    k = int(np.argmax(np.abs(err)))
    return float(err[k]), float(t[k])


def test_paper_twin_increment_compliance_after_a_preload_is_the_closed_form(paper_preloaded) -> None:  # type: ignore[no-untyped-def]
    t, f, x, program = paper_preloaded
    res = analyze_creep(t, f, x, program, diameter_m=D, length_m=L0, kc_n_per_m=KC, fit_from_s=0.1)
    assert res.preload is not None and res.preload.stress_ratio == pytest.approx(1 / 9, rel=0.05)
    assert res.resampled_t_s[0] < 0.11 and res.resampled_t_s[-1] > 25
    err, at = _worst(res, _paper_increment_compliance)
    assert abs(err) < 0.01, f"J(t) off the closed form by {err:+.2%} at {at:.3g} s"
    for key in ("0.1", "1", "10"):
        assert res.compliance_at[key] == pytest.approx(float(_paper_increment_compliance(np.array(float(key)))), rel=0.01)
    # The flow dashpot: η1 = L0/(A K_e), no longer low by the preload's share.
    eta1 = L0 / (AREA * LinearFibrilParams().ke_m_per_n_s)
    assert res.burgers is not None and res.burgers.parameters["eta1_pa_s"] == pytest.approx(eta1, rel=0.01)

    # Without the subtraction the preload's own creep is in J: +6 % at 10 s, η1 about 10 % low.
    raw = analyze_creep(t, f, x, program, diameter_m=D, length_m=L0, kc_n_per_m=KC, fit_from_s=0.1,
                        subtract_preload=False)
    assert raw.preload is None
    assert raw.compliance_at["10"] / float(_paper_increment_compliance(np.array(10.0))) - 1 > 0.05
    assert raw.burgers is not None and raw.burgers.parameters["eta1_pa_s"] < 0.92 * eta1


def test_realistic_twin_increment_compliance_after_a_preload_is_the_closed_form() -> None:
    program = creep(PRELOAD_N, 1.0, LOAD_N, 0.005, 30.0)
    run = run_program(program, FIBRIL)
    res = analyze_creep(run.t_s, run.f_n, run.x_p_m, program, diameter_m=D, length_m=L0, kc_n_per_m=KC, fit_from_s=0.1)
    err, at = _worst(res, lambda tt: creep_compliance_per_pa(FIBRIL, tt))
    assert abs(err) < 0.01, f"J(t) off the closed form by {err:+.2%} at {at:.3g} s"
    raw = analyze_creep(run.t_s, run.f_n, run.x_p_m, program, diameter_m=D, length_m=L0, kc_n_per_m=KC,
                        fit_from_s=0.1, subtract_preload=False)
    raw_err, _ = _worst(raw, lambda tt: creep_compliance_per_pa(FIBRIL, tt))
    assert raw_err > 0.01, "the preload's continuing creep shows without the subtraction"
    # What was subtracted grows with the time under the preload (its units still retard, its dashpot flows).
    sub = res.preload.subtracted_at if res.preload else {}
    assert 0 < sub["0.1"] < sub["1"] < sub["10"]


def test_each_creep_strain_figure_is_stored_once() -> None:
    # The strain at the hold's end lives at the top; the recovery gives what came back and what stayed.
    pre_n, ramp_s = 0.0314e-6, 0.01
    program = creep(pre_n, 1.0, HOLD_N, ramp_s, 3.0, recovery_s=3.0, release_s=ramp_s)
    res = _analyze(run_program(program, FIBRIL), program).as_dict()
    rec = res["recovery"]
    assert set(rec) == {"recovered_strain", "permanent_strain", "recovered_fraction", "recovery_s"}
    assert rec["recovered_strain"] == pytest.approx(res["strain_at_hold_end"] - rec["permanent_strain"], rel=1e-12)


def test_a_hold_too_short_to_subtract_the_preload_says_so_and_keeps_its_figures() -> None:
    program = creep(0.05e-6, 0.3, HOLD_N, 0.01, 0.2)
    run = run_program(program, FIBRIL)
    res = analyze_creep(run.t_s, run.f_n, run.x_p_m, program, diameter_m=D, length_m=L0, kc_n_per_m=KC,
                        points_per_decade=2)
    assert res.preload is None and any("preload's own creep included" in w for w in res.warnings), res.warnings
    assert res.stress_pa == pytest.approx((HOLD_N - 0.05e-6) / AREA, rel=0.02)
    # With the default resampling the same record is long enough to subtract it.
    assert analyze_creep(run.t_s, run.f_n, run.x_p_m, program, diameter_m=D, length_m=L0, kc_n_per_m=KC).preload is not None
