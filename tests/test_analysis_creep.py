"""Creep analysis: exact synthetic records, then J(t) and the Prony fit recovered from the twin's known fibril."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.analysis import ANALYSIS_VERSION, AnalysisError, CreepTiming, analyze_creep
from app.analysis.creep import burgers_compliance, prony_compliance, sls_compliance
from controller import creep, step
from fibril_runs import NO_NOISE, Run, run_program
from hardware.sim import RealisticFibrilParams, SensorParams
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
    assert res.recovery.strain_at_hold_end == pytest.approx(strain(hold_end) - ref, abs=0.01 * scale)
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
