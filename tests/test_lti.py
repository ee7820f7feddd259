"""ZOH discretisation and the per-tick filter runner (controller/lti.py) against closed forms and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from controller.laws import discretise_estimator, discretise_feedforward, estimator_tf, feedforward_tf
from controller.lti import Filter2, zoh
from controller.params import NominalModel

TS = 1e-3


def _sorted(z: np.ndarray) -> np.ndarray:
    return np.sort_complex(np.asarray(z, complex))


def test_poles_map_to_exp_of_continuous_poles() -> None:
    # (s + 30)(s + 5000): real poles, one of them the fibril-like fast pole.
    ss = zoh([2.0, 1.0], list(np.polymul([1, 30], [1, 5000])), TS)
    np.testing.assert_allclose(_sorted(ss.poles), _sorted(np.exp(np.array([-30.0, -5000.0]) * TS)), rtol=1e-12, atol=1e-15)


def test_complex_poles_map_to_exp_of_continuous_poles() -> None:
    wn, zeta = 2 * math.pi * 150, 0.7
    p = -zeta * wn + 1j * wn * math.sqrt(1 - zeta**2)
    ss = zoh([wn * wn], [1.0, 2 * zeta * wn, wn * wn], TS)
    np.testing.assert_allclose(_sorted(ss.poles), _sorted(np.exp(np.array([p, p.conjugate()]) * TS)), rtol=1e-12)


def test_feedforward_dc_gain_is_inverse_cantilever_plus_fibril_compliance() -> None:
    """FF inverse model 1/K_c + G_f (eq. 5–7): DC gain 1/K_c + 1/K_f, kept exactly by ZOH."""
    nom = NominalModel()
    ss = discretise_feedforward(nom, TS)
    assert ss.dc_gain == pytest.approx(1 / nom.kc_n_per_m + 1 / nom.kf_n_per_m, rel=1e-12)
    # ...and the same figure from running the filter on a constant input until it settles.
    f = Filter2(ss)
    y = 0.0
    for _ in range(5000):
        y = f.step(1.0)
    assert y == pytest.approx(1 / nom.kc_n_per_m + 1 / nom.kf_n_per_m, rel=1e-9)


def test_feedforward_is_biproper_with_cantilever_compliance_as_feedthrough() -> None:
    nom = NominalModel(kc_n_per_m=4.0)
    assert discretise_feedforward(nom, TS).d == pytest.approx(1 / 4.0, rel=1e-12)


def test_estimator_dc_gain_is_series_springs() -> None:
    """Estimator K_c/(1 + K_c G_f) (eq. 9): DC gain K_c K_f / (K_c + K_f)."""
    nom = NominalModel(kf_n_per_m=0.5)
    ss = discretise_estimator(nom, TS)
    assert ss.dc_gain == pytest.approx(5.0 * 0.5 / 5.5, rel=1e-12)


def test_feedforward_poles_sit_at_exp_of_its_continuous_poles() -> None:
    nom = NominalModel()
    tf, ss = feedforward_tf(nom), discretise_feedforward(nom, TS)
    np.testing.assert_allclose(_sorted(ss.poles), _sorted(np.exp(np.roots(tf[1]) * TS)), rtol=1e-10)
    # The fibril's fast pole is near −5000 rad/s: ZOH maps it inside the unit circle near 0.
    fast = np.min(np.roots(feedforward_tf(nom)[1]).real)
    assert fast < -4000


@pytest.mark.parametrize("kf", [0.019, 0.19, 0.33, 2.0])
def test_estimator_is_the_exact_inverse_of_the_discrete_feedforward(kf: float) -> None:
    """FF_d(z)·Est_d(z) = 1 on the unit circle (eq. 9 is the inverse of eq. 5–7), from scipy's own ZOH."""
    nom = NominalModel(kf_n_per_m=kf, df_ns_per_m=0.05 * kf / 0.33, mf_kg=1e-5 * kf / 0.33)
    num_d, den_d, _ = signal.cont2discrete(feedforward_tf(nom), TS, method="zoh")
    est = discretise_estimator(nom, TS)
    z = np.exp(1j * 2 * np.pi * np.array([0.01, 1.0, 10.0, 100.0, 499.0]) * TS)
    ff_z = np.polyval(np.ravel(num_d), z) / np.polyval(den_d, z)
    est_z = np.array([complex(est.c @ np.linalg.solve(zz * np.eye(2) - est.a, est.b) + est.d) for zz in z])
    np.testing.assert_allclose(ff_z * est_z, 1.0, rtol=1e-9)
    # Its poles are the feed-forward's discrete zeros: inside the unit circle (a stable estimator), and
    # the slow one (the series-spring pole, −109 rad/s for the paper's fibril) sits near exp(p·T)
    # (ZOH maps zeros only approximately: 0.891 against 0.897 for the paper's nominal).
    assert np.all(np.abs(est.poles) < 1.0)
    p_cont = np.roots(estimator_tf(nom)[1])
    if np.all(np.isreal(p_cont)):
        slow = float(np.max(p_cont.real))
        assert np.max(est.poles.real) == pytest.approx(np.exp(slow * TS), abs=0.02)


def test_filter_runs_the_same_sequence_as_scipy_dlsim() -> None:
    nom = NominalModel()
    num, den = feedforward_tf(nom)
    rng = np.random.default_rng(1)
    u = rng.standard_normal(300)
    f = Filter2(zoh(num, den, TS))
    y = np.array([f.step(float(v)) for v in u])
    _, y_ref = signal.dlsim(signal.cont2discrete((num, den), TS, method="zoh"), u)
    np.testing.assert_allclose(y, np.ravel(y_ref), rtol=1e-9, atol=1e-12 * np.max(np.abs(y)))


def test_first_order_filter_and_pure_gain() -> None:
    a = 20.0
    f1 = Filter2(zoh([a], [1.0, a], TS))
    ys = [f1.step(1.0) for _ in range(4)]
    # ZOH of a/(s + a): y[k] = 1 − exp(−a k T) for a unit step from rest.
    np.testing.assert_allclose(ys, [1 - math.exp(-a * k * TS) for k in range(4)], rtol=1e-12, atol=1e-15)
    g = Filter2(zoh([3.0], [1.0], TS))
    assert g.step(2.0) == 6.0


def test_reset_puts_filter_in_steady_state() -> None:
    nom = NominalModel()
    ss = discretise_feedforward(nom, TS)
    f = Filter2(ss)
    f.reset(2e-7)
    assert f.step(2e-7) == pytest.approx(ss.dc_gain * 2e-7, rel=1e-12)
    f.reset()
    assert f.step(0.0) == 0.0


def test_filter_rejects_order_above_two_and_bad_period() -> None:
    with pytest.raises(ValueError):
        Filter2(zoh([1.0], [1.0, 3.0, 3.0, 1.0], TS))
    with pytest.raises(ValueError):
        zoh([1.0], [1.0, 1.0], 0.0)


def test_the_realisation_and_its_zoh_agree_with_scipy_signal_bit_for_bit() -> None:
    """`tf2ss`/`zoh` are the console's own (so it need not import scipy.signal); scipy's are the reference."""
    import numpy as np
    from scipy import signal

    from controller.lti import tf2ss, zoh

    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(0, 4))
        den = np.concatenate([[rng.uniform(0.1, 5)], rng.uniform(0.01, 1e4, n)]) * 10 ** rng.uniform(-8, 2)
        num = rng.normal(size=int(rng.integers(0, n + 1)) + 1) * 10 ** rng.uniform(-8, 2)
        for ours, ref in zip(tf2ss(num, den), signal.tf2ss(num, den)):
            np.testing.assert_array_equal(ours, ref)
        ad, bd, cd, dd, _ = signal.cont2discrete(signal.tf2ss(num, den), 1e-3, method="zoh")
        z = zoh(num, den, 1e-3)
        np.testing.assert_array_equal(z.a, ad)
        np.testing.assert_array_equal(z.b, bd.ravel())
        np.testing.assert_array_equal(z.c, cd.ravel())
        assert z.d == float(np.squeeze(dd))
