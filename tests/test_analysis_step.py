"""Step analysis: force metrics plus the strain response, on a hand-checked first-order record and on the twin."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.analysis import AnalysisError, analyze_step
from app.analysis.step import step_time_s
from controller import Hold, Program, step
from fibril_runs import run_program
from hardware.sim import RealisticFibrilParams
from hardware.sim.fibril_analytic import creep_compliance_per_pa

D, L0, KC = 200e-9, 50e-6, 5.0
AREA = math.pi * D ** 2 / 4


def test_first_order_step_gives_the_known_rise_and_strain() -> None:
    # Force rises as 1 − e^{−t/τ}; the fibril is a spring E: strain step ΔF/(A E), secant modulus E.
    tau, e, f0, df = 0.05, 300e6, 0.5e-6, 0.5e-6
    program = step(f0, df, 1.0, 3.0)
    t = np.arange(3000) * 1e-3
    f = f0 + df * np.where(t >= 1.0, -np.expm1(-(t - 1.0) / tau), 0.0)
    x = 10e-6 + (f / AREA / e) * L0 + f / KC
    res = analyze_step(t, f, x, program, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    assert res.step_at_s == 1.0
    assert res.metrics["rise_time_s"] == pytest.approx(tau * math.log(9), rel=0.01)
    assert res.stress_step_pa == pytest.approx(df / AREA, rel=1e-9)
    assert res.strain_step == pytest.approx(df / AREA / e, rel=1e-6)
    assert res.secant_modulus_pa == pytest.approx(e, rel=1e-6)
    assert res.strain_init == pytest.approx(0.0, abs=1e-15)  # the record starts at the preload
    assert res.strain_final == pytest.approx(res.strain_step, rel=1e-9)
    assert res.strain_time_to_90pct_s == pytest.approx(tau * math.log(10), abs=1.5e-3)
    assert abs(res.strain_rate_end_per_s) < 1e-9
    json.dumps(res.as_dict())


def test_a_program_without_a_step_is_refused() -> None:
    with pytest.raises(AnalysisError):
        step_time_s(Program([Hold(1e-6, 1.0), Hold(1e-6, 1.0)]))


def test_step_on_the_twin_reports_the_fibril_creep_under_the_step_hold() -> None:
    fib = RealisticFibrilParams().linear_viscoelastic()
    program = step(0.3e-6, 0.3e-6, 2.0, 12.0)
    run = run_program(program, fib)
    res = analyze_step(run.t_s, run.f_n, run.x_p_m, program, diameter_m=D, length_m=L0, kc_n_per_m=KC)
    assert res.metrics["step_n"] == pytest.approx(0.3e-6, rel=1e-9)
    # Strain rate over the last 3 s of the hold: mostly the 10 s and 100 s units and the flow, which
    # see the 0.3 µN preload from t = 0 and the step from t = 2 s (superposition of two steps).
    s1, s2 = 0.3e-6 / AREA, 0.3e-6 / AREA
    tt = np.linspace(9.0, 12.0, 500)
    want = np.polyfit(tt, s1 * creep_compliance_per_pa(fib, tt) + s2 * creep_compliance_per_pa(fib, tt - 2.0), 1)[0]
    assert res.strain_rate_end_per_s == pytest.approx(want, rel=0.05)
    assert res.secant_modulus_pa is not None and 0.6 * fib.modulus_lin_pa < res.secant_modulus_pa < fib.modulus_lin_pa
    # The record starts at slack: the preload strain is that of 0.3 µN held for 2 s.
    assert res.strain_init == pytest.approx(s1 * float(creep_compliance_per_pa(fib, 1.9)), rel=0.01)


def test_a_runs_step_figures_are_its_analysis_and_need_no_geometry() -> None:
    """The run's analysis gives the step metrics of `analyze_step`; without a diameter it still gives the force figures."""
    from app.protocols import StepProtocol
    from app.runs.analysis import analyze_run
    from app.simulation import StepExperiment, simulate
    from app.loop import COL
    from controller import ControllerKind, step_metrics

    proto = StepProtocol(preload_uN=0.2, step_uN=0.5, step_at_s=0.5, duration_s=1.5)
    sim = simulate(StepExperiment(controller=ControllerKind.TWO_DOF_MEC, preload_n=0.2e-6, step_n=0.5e-6,
                                  step_at_s=0.5, duration_s=1.5))
    rows = sim.rows
    t, f = rows[:, COL["t_s"]], rows[:, COL["f_n"]]
    stored = analyze_run("step", proto.model_dump(), rows, {"diameter_m": D, "length_m": L0}, KC)
    assert "error" not in stored
    no_diameter = analyze_run("step", proto.model_dump(), rows, {"diameter_m": None, "length_m": L0}, KC)
    assert "diameter" in no_diameter["error"]
    # Independently: the metrics of the stored command column (the loop's own record of the program).
    expected = step_metrics(t, f, rows[:, COL["f_cmd_n"]], 0.5).as_dict()
    for got in (stored["metrics"], no_diameter["metrics"]):
        for key in ("overshoot_n", "overshoot_pct", "settling_time_s", "settling_band_n", "noise_std_n", "rise_time_s",
                    "steady_state_error_n", "iae_n_s"):
            assert got[key] == expected[key], key
        assert got["smoothed"] == expected["smoothed"]
    assert expected["settling_time_s"] is not None and expected["overshoot_n"] > expected["smoothed"]["overshoot_n"]
