"""Controller stability on a fibril whose stiffness changes tenfold: linearised prediction, then the twin."""

from __future__ import annotations

import numpy as np
import pytest

from controller import ControllerKind, ControllerSettings, Hold, NominalModel, PIGains, Program, Ramp
from controller.stability import (
    LoopModel, check_stability, fibril_stiffness_n_per_m, kelvin_voigt_compliance,
    sample_nominal, spectral_radius, stiffness_ratio_limit,
)
from fibril_runs import run_program
from hardware.sim import RealisticFibrilParams, SensorParams

FIB = RealisticFibrilParams()  # d = 200 nm, L0 = 50 µm, E_lin = 300 MPa, E_0 = 30 MPa
K_TOE = fibril_stiffness_n_per_m(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa * FIB.toe_modulus_ratio)
K_LIN = fibril_stiffness_n_per_m(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa)


def test_sample_stiffness_and_nominal() -> None:
    # Science notes §1: k_f = E·A/L0 = 0.019 N/m at zero strain and 0.19 N/m in the linear region.
    assert K_TOE == pytest.approx(0.0188, rel=0.01) and K_LIN == pytest.approx(0.188, rel=0.01)
    nom = sample_nominal(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa)
    paper = NominalModel()
    assert nom.kf_n_per_m == pytest.approx(K_LIN, rel=1e-12)
    assert nom.df_ns_per_m / nom.kf_n_per_m == pytest.approx(paper.df_ns_per_m / paper.kf_n_per_m, rel=1e-12)
    assert nom.mf_kg / nom.kf_n_per_m == pytest.approx(paper.mf_kg / paper.kf_n_per_m, rel=1e-12)


def test_fb_on_a_spring_matches_the_hand_derived_loop() -> None:
    # With a piezo far faster than the loop, q[k+1] = u[k]. FB only on f = k_s q:
    #   u[k] = −(K_p + K_i T) k_s q[k] + I[k],  I[k+1] = I[k] − K_i T k_s q[k]
    # so z² − (1 − k_s(K_p + K_i T)) z − k_s K_p = 0.
    kp, ki, t, kf, kc = 0.8, 300.0, 1e-3, 0.5, 5.0
    ks = kc * kf / (kc + kf)
    settings = ControllerSettings(kind=ControllerKind.FB, gains=PIGains(kp_m_per_n=kp, ki_m_per_n_s=ki))
    roots = np.roots([1.0, -(1.0 - ks * (kp + ki * t)), -ks * kp])
    loop = LoopModel(piezo_bandwidth_hz=1e7, piezo_damping=1.0)
    assert spectral_radius(settings, kf, loop) == pytest.approx(float(np.max(np.abs(roots))), rel=1e-6)
    # Unstable once K_p k_s > 1 (the product of the roots leaves the unit circle).
    hot = ControllerSettings(kind=ControllerKind.FB, gains=PIGains(kp_m_per_n=1.2 / ks, ki_m_per_n_s=ki))
    assert spectral_radius(hot, kf, loop) > 1.0


PAPER = [k for k in ControllerKind if k.is_paper]


def test_all_three_are_stable_on_the_papers_own_plant() -> None:
    # The paper's Sec. IV: K_f 0.33 N/m Kelvin–Voigt fibril, nominal exact or 20 % off.
    for kind in PAPER:
        settings = ControllerSettings(kind=kind)
        for err in (0.0, 0.2):
            g = 1.0 + err
            compliance = kelvin_voigt_compliance(0.33 * g, 0.05 * g, 1e-5 * g)
            assert spectral_radius(settings, compliance) < 1.0, (kind, err)


def test_stability_report_from_toe_to_linear_with_the_sample_nominal() -> None:
    nominal = sample_nominal(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa)
    reports = {kind: check_stability(ControllerSettings(kind=kind, nominal=nominal), K_TOE, K_LIN) for kind in PAPER}
    assert all(r.stable for r in reports.values()), {k.value: r.message for k, r in reports.items()}
    # Discretising eq. 9 on its own instead of inverting the discrete feed-forward would lose the MEC
    # over the whole range: FF_d·Est_d exceeds 1 at 1–10 Hz when K_f ≪ K_c, and a soft fibril cannot
    # hold the positive inner loop in check.
    separate = check_stability(ControllerSettings(kind=ControllerKind.TWO_DOF_MEC, nominal=nominal), K_TOE, K_LIN,
                               loop=LoopModel(separate_zoh_estimator=True))
    assert not separate.stable and separate.max_spectral_radius > 1.0
    lo, hi = separate.unstable_ranges_n_per_m[0]
    assert lo == pytest.approx(K_TOE) and hi == pytest.approx(K_LIN)
    assert "unstable" in separate.message


def test_mec_known_limit_when_the_fibril_is_much_stiffer_than_the_nominal() -> None:
    # Nominal at the toe stiffness: stable up to a few times the nominal, unstable deep in the linear region (10×).
    toe_nominal = sample_nominal(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa * FIB.toe_modulus_ratio)
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF_MEC, nominal=toe_nominal)
    loop = LoopModel()
    ratio = stiffness_ratio_limit(settings, loop=loop)
    assert ratio is not None and 1.5 < ratio < 10.0
    assert spectral_radius(settings, 0.9 * ratio * K_TOE, loop) < 1.0 < spectral_radius(settings, 1.1 * ratio * K_TOE, loop)
    # FB only and 2-DOF have no such limit over this range.
    for kind in (ControllerKind.FB, ControllerKind.TWO_DOF):
        assert check_stability(ControllerSettings(kind=kind, nominal=toe_nominal), K_TOE, K_LIN).stable


# -- the twin: a force ramp from the toe (0.11 µN ends the toe) deep into the linear region ----------

RAMP = Program([Hold(0.0, 0.5), Ramp(0.0, 1.5e-6, 3.0), Hold(1.5e-6, 3.0)])


def _ramp_run(settings: ControllerSettings, separate: bool = False):  # type: ignore[no-untyped-def]
    """Run RAMP on the default fibril with realistic noise (optionally with eq. 9 discretised on its own)."""
    return run_program(RAMP, FIB, sensors=SensorParams(), settings=settings, separate_zoh_estimator=separate)


def _behaves(run) -> bool:  # type: ignore[no-untyped-def]
    """Stable on the twin: not ruptured, no oscillation (tick-to-tick force steps at the noise level), error not growing."""
    if run.rig.plant.ruptured:
        return False
    taut = run.t_s >= 1.0
    jitter = float(np.std(np.diff(run.f_n[taut])))
    e = np.abs(run.f_n - run.f_cmd_n)
    first, last = e[(run.t_s >= 3.5) & (run.t_s < 4.0)], e[run.t_s >= 6.0]
    return jitter < 8e-9 and float(np.mean(last)) <= float(np.mean(first)) + 3e-9


@pytest.mark.parametrize("kind", [ControllerKind.FB, ControllerKind.TWO_DOF])
def test_fb_and_2dof_stay_stable_on_the_twin_from_toe_to_linear(kind: ControllerKind) -> None:
    nominal = sample_nominal(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa)
    assert _behaves(_ramp_run(ControllerSettings(kind=kind, nominal=nominal)))


def test_a_separately_discretised_estimator_fails_on_the_twin_as_predicted() -> None:
    nominal = sample_nominal(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa)
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF_MEC, nominal=nominal)
    assert not check_stability(settings, K_TOE, K_LIN, loop=LoopModel(separate_zoh_estimator=True)).stable
    assert not _behaves(_ramp_run(settings, separate=True))


def test_mec_with_a_stiff_nominal_is_predicted_stable_and_tracks_on_the_twin() -> None:
    # With the law as it is, a nominal K_f of ≳ K_c/4 keeps FF_d·Est_d close enough to 1.
    nominal = sample_nominal(FIB.diameter_m, FIB.length_m, 10 * FIB.modulus_lin_pa)
    settings = ControllerSettings(kind=ControllerKind.TWO_DOF_MEC, nominal=nominal)
    assert check_stability(settings, K_TOE, K_LIN).stable
    run = _ramp_run(settings)
    assert _behaves(run)
    ramping = run.t_s >= 1.0
    assert np.max(np.abs(run.f_n - run.f_cmd_n)[ramping]) < 0.03e-6  # 2 % of the final force


def test_mec_on_the_twin_stable_with_the_sample_nominal_and_limited_with_the_toe_one() -> None:
    kind = ControllerKind.TWO_DOF_MEC
    lin = sample_nominal(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa)
    toe = sample_nominal(FIB.diameter_m, FIB.length_m, FIB.modulus_lin_pa * FIB.toe_modulus_ratio)
    assert _behaves(_ramp_run(ControllerSettings(kind=kind, nominal=lin)))
    assert not _behaves(_ramp_run(ControllerSettings(kind=kind, nominal=toe)))
