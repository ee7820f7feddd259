"""The simulated closed loop against the paper's closed-loop transfer functions (eq. 11, 14, 16).

With noise, quantisation and plastic extension off and no clamping, the twin + controller is
linear, so the recorded force must equal the command filtered by the closed-loop transfer
function. That function is built here independently of the console's code: each block is
ZOH-discretised from its continuous transfer function with `scipy.signal.cont2discrete`, and the
blocks are combined with the loop's timing (read f[k], x_p[k]; command u[k], held over [k, k+1)):

    FB only  (eq. 11)  f/r = P C / (1 + P C)
    2-DOF    (eq. 14)  f/r = P (F + C) / (1 + P C)
    2-DOF+MEC (eq. 16) f/r = P (F + C) / (1 + (F + C) P − F H P_p)

P = ZOH(G_p G_cf) (command → force), P_p = ZOH(G_p) (command → piezo position), F = ZOH of the
feed-forward inverse model 1/K_c + G_f, H = 1/F (the estimator K_c/(1 + K_c G_f) of eq. 9, run
as the exact inverse of the discrete feed-forward),
C = K_p + K_i T_s z/(z − 1) (backward-Euler PI). In continuous time with H = G_cf^nom and
F = 1/G_cf^nom the MEC expression is exactly eq. 16.

The MEC closed loop is of order 11 with clustered poles near z = 0.993; multiplying its
polynomials in floating point alone loses about eight digits, so the polynomials are formed in
exact rational arithmetic and the difference equation is run in 50-digit decimals.
"""

from __future__ import annotations

from decimal import Decimal, localcontext
from fractions import Fraction

import numpy as np
import pytest
from scipy import signal

from app.loop.tick import run_offline
from app.simulation import StepExperiment, build_loop, rest_position_m, simulate
from controller import ControllerKind
from hardware.sim import LinearFibrilParams, SensorParams, TwinParams

QUIET = SensorParams(force_noise_n=0.0, force_lsb_n=0.0, position_noise_m=0.0, position_lsb_m=0.0)
LINEAR_TWIN = TwinParams(sensors=QUIET, fibril=LinearFibrilParams(ke_m_per_n_s=0.0))

Poly = list[Fraction]


def _c2d(num: list[float], den: list[float], ts: float) -> tuple[Poly, Poly]:
    """ZOH of num(s)/den(s) as exact rationals of the float coefficients (descending powers of z)."""
    n, d, _ = signal.cont2discrete((num, den), ts, method="zoh")
    return [Fraction(float(c)) for c in np.ravel(n)], [Fraction(float(c)) for c in np.ravel(d)]


def _mul(*ps: Poly) -> Poly:
    out = [Fraction(1)]
    for p in ps:
        acc = [Fraction(0)] * (len(out) + len(p) - 1)
        for i, x in enumerate(out):
            for j, y in enumerate(p):
                acc[i + j] += x * y
        out = acc
    return out


def _add(*ps: Poly) -> Poly:
    n = max(len(p) for p in ps)
    out = [Fraction(0)] * n
    for p in ps:
        for i, c in enumerate(p):
            out[n - len(p) + i] += c
    return out


def _neg(p: Poly) -> Poly:
    return [-c for c in p]


def _lfilter_exact(num: Poly, den: Poly, x: np.ndarray) -> np.ndarray:
    """y = num(z)/den(z) x from rest, num and den in descending powers of z, run in 50-digit decimals."""
    with localcontext() as ctx:
        ctx.prec = 50
        num = [Fraction(0)] * (len(den) - len(num)) + num
        a0 = den[0]
        b = [Decimal(c.numerator) / Decimal(c.denominator) for c in (c / a0 for c in num)]
        a = [Decimal(c.numerator) / Decimal(c.denominator) for c in (c / a0 for c in den)]
        xs = [Decimal(float(v)) for v in x]
        ys: list[Decimal] = []
        for k in range(len(xs)):
            acc = Decimal(0)
            for i in range(min(len(a), k + 1)):
                acc += b[i] * xs[k - i]
                if i:
                    acc -= a[i] * ys[k - i]
            ys.append(acc)
        return np.array([float(v) for v in ys])


def _closed_loop_tf(exp: StepExperiment) -> tuple[Poly, Poly]:
    """(num, den) in z of f/r for the experiment's controller, from continuous blocks."""
    twin = exp.twin_params()
    ts = twin.period_s
    true = twin.fibril.with_error(twin.model_error)
    nom = exp.settings.nominal
    wn = twin.piezo.natural_frequency_rad_s()
    zeta = twin.piezo.damping
    kc = twin.kc_n_per_m
    gp_num, gp_den = [wn * wn], [1.0, 2 * zeta * wn, wn * wn]
    # G_cf = G_c / (1 + G_c G_f) with the true parameters.
    gcf_num = [kc * true.mf_kg, kc * true.df_ns_per_m, kc * true.kf_n_per_m]
    gcf_den = [true.mf_kg, true.df_ns_per_m, true.kf_n_per_m + kc]
    pn, pd = _c2d(list(np.polymul(gp_num, gcf_num)), list(np.polymul(gp_den, gcf_den)), ts)
    ppn, ppd = _c2d(gp_num, gp_den, ts)
    m, d, k, kcn = nom.mf_kg, nom.df_ns_per_m, nom.kf_n_per_m, nom.kc_n_per_m
    fn, fd = _c2d([m, d, k + kcn], [kcn * m, kcn * d, kcn * k], ts)  # 1/K_c + G_f (eq. 5–7)
    hn, hd = fd, fn  # eq. 9 K_c/(1 + K_c G_f), run as the exact inverse of the discrete feed-forward
    kp, ki = exp.settings.gains.kp_m_per_n, exp.settings.gains.ki_m_per_n_s
    cn = [Fraction(kp) + Fraction(ki) * Fraction(ts), Fraction(-kp)]
    cd = [Fraction(1), Fraction(-1)]
    if exp.controller is ControllerKind.FB:
        return _mul(pn, cn), _add(_mul(pd, cd), _mul(pn, cn))
    sn = _add(_mul(fn, cd), _mul(cn, fd))  # F + C = sn / (fd cd)
    if exp.controller is ControllerKind.TWO_DOF:
        return _mul(pn, sn), _mul(fd, _add(_mul(pd, cd), _mul(pn, cn)))
    num = _mul(pn, sn, hd, ppd)
    den = _add(_mul(fd, cd, pd, hd, ppd), _mul(sn, pn, hd, ppd), _neg(_mul(fn, hn, ppn, pd, cd)))
    return num, den


@pytest.mark.parametrize("model_error", [0.0, 0.2, -0.3])
@pytest.mark.parametrize("kind", [k for k in ControllerKind if k.is_paper])
def test_simulated_step_matches_closed_loop_transfer_function(kind: ControllerKind, model_error: float) -> None:
    exp = StepExperiment(controller=kind, model_error=model_error, twin=LINEAR_TWIN, duration_s=0.8, step_at_s=0.1)
    res = simulate(exp)
    r, f = res.column("f_cmd_n"), res.column("f_n")
    expected = _lfilter_exact(*_closed_loop_tf(exp), r)
    assert np.max(np.abs(expected[res.column("t_s") >= 0.1])) > 0.3 * exp.step_n  # the step is in the record
    assert np.max(np.abs(f - expected)) < 1e-9 * exp.step_n


def test_fb_transfer_function_differs_from_two_dof() -> None:
    """The comparison above can tell the controllers apart: FB's closed loop does not fit a 2-DOF run."""
    exp = StepExperiment(controller=ControllerKind.TWO_DOF, twin=LINEAR_TWIN, duration_s=0.3, step_at_s=0.1)
    res = simulate(exp)
    fb_tf = _closed_loop_tf(exp.model_copy(update={"controller": ControllerKind.FB}))
    wrong = _lfilter_exact(*fb_tf, res.column("f_cmd_n"))
    assert np.max(np.abs(res.column("f_n") - wrong)) > 0.5 * exp.step_n


@pytest.mark.parametrize("preload_n", [0.0, 0.3e-6])
def test_force_estimate_equals_measured_force_once_settled(preload_n: float) -> None:
    """Zero model error, no noise, K_e = 0: f_hat (eq. 9) converges to the measured force, f_cmp to 0."""
    # The PI mode (K_i G_cf(0) ≈ 1.2 rad/s) decays slowly: 12 s leave it below 1e-9 of the step.
    exp = StepExperiment(
        controller=ControllerKind.TWO_DOF_MEC, twin=LINEAR_TWIN, duration_s=12.0, step_at_s=0.5, preload_n=preload_n
    )
    loop = build_loop(exp)
    rows = run_offline(loop)
    ctrl = loop.controller
    f_last = rows[-1, 3]
    # f_hat is a deviation from the zero reference f0 (the force measured at the start).
    assert loop.f0 == pytest.approx(preload_n, abs=1e-18)
    assert ctrl.f_hat + loop.f0 == pytest.approx(f_last, rel=1e-9, abs=1e-18)
    assert f_last == pytest.approx(preload_n + exp.step_n, rel=1e-8)
    f_cmp = rows[:, 9]
    settled = rows[:, 1] >= 11.0
    assert np.max(np.abs(f_cmp[settled])) < 1e-8 * exp.step_n
    # ...while during the step the estimate and the measurement do differ (the test can fail).
    assert np.max(np.abs(f_cmp)) > 1e-3 * exp.step_n


def test_model_error_leaves_a_compensation_offset() -> None:
    """With 20 % model error the estimate no longer matches: f_cmp settles at the model mismatch, not 0."""
    exp = StepExperiment(controller=ControllerKind.TWO_DOF_MEC, model_error=0.2, twin=LINEAR_TWIN, duration_s=12.0, step_at_s=0.5)
    res = simulate(exp)
    twin = exp.twin_params()
    kf_true = twin.fibril.with_error(0.2).kf_n_per_m
    kc, kf = twin.kc_n_per_m, exp.settings.nominal.kf_n_per_m
    # Settled: x_p − x_p0 = f (1/K_c + 1/K_f^true), f_hat = x_p K_c K_f / (K_c + K_f) (nominal).
    f = res.column("f_n")[-1]
    dx = f * (1 / kc + 1 / kf_true)
    expected_cmp = dx * kc * kf / (kc + kf) - f
    assert res.column("f_cmp_n")[-1] == pytest.approx(expected_cmp, rel=1e-6)
    assert res.column("x_p_m")[-1] == pytest.approx(rest_position_m(twin, f), rel=1e-9)


@pytest.mark.parametrize("kind", [ControllerKind.FB, ControllerKind.TWO_DOF])
def test_plastic_creep_leaves_the_pi_a_ramp_error(kind: ControllerKind) -> None:
    """With eq. 19 the fibril creeps at K_e f, so the piezo must ramp at that rate: K_i e = K_e (r − e),
    e = K_e r / (K_i + K_e) once settled, for FB only and 2-DOF alike (the FF is constant then)."""
    twin = TwinParams(sensors=QUIET)
    exp = StepExperiment(controller=kind, twin=twin, duration_s=30.0, step_at_s=1.0)
    res = simulate(exp)
    ke, ki = twin.fibril.ke_m_per_n_s, exp.settings.gains.ki_m_per_n_s
    e = res.column("f_cmd_n")[-1] - res.column("f_n")[-1]
    assert e == pytest.approx(ke * exp.step_n / (ki + ke), rel=1e-4)


def test_mec_removes_the_creep_error() -> None:
    """The MEC sees the creep as a model error (x_p grows, f does not) and its FF path supplies the ramp."""
    twin = TwinParams(sensors=QUIET)
    res = simulate(StepExperiment(controller=ControllerKind.TWO_DOF_MEC, twin=twin, duration_s=30.0, step_at_s=1.0))
    e = res.column("f_cmd_n")[-1] - res.column("f_n")[-1]
    fb_error = twin.fibril.ke_m_per_n_s * 0.5e-6 / (4.0 + twin.fibril.ke_m_per_n_s)
    assert abs(e) < 1e-3 * fb_error
    # ...while the piezo keeps moving to follow the creep.
    x = res.column("x_p_m")
    assert x[-1] - x[-1001] == pytest.approx(twin.fibril.ke_m_per_n_s * res.column("f_n")[-1] * 1.0, rel=1e-3)
