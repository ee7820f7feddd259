"""The compiled closed loop (app.fastsim) against the console's ClosedLoop.tick, tick for tick."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

import app.fastsim as fastsim
from app.cli import main
from app.loop.tick import ClosedLoop, run_offline
from app.simulation import StepExperiment, build_loop, simulate
from app.loop import COL, COLUMNS, Ring
from controller import ControllerKind, Hold, Program, Ramp, Sine, creep, sine
from controller.safety import LimitMonitor, SafetyLimits
from hardware.sim import PaperPlant, SensorParams, SimulatedRig, TwinParams

from conftest import ROOT


@pytest.fixture(scope="module", autouse=True)
def _kernel() -> Iterator[None]:
    """Compile (or load) the kernel once for the module, so no test pays for it."""
    fastsim.compile_kernel()
    yield


def _assert_same_rows(python: np.ndarray, compiled: np.ndarray) -> None:
    assert python.shape == compiled.shape
    for name in COLUMNS:
        np.testing.assert_array_equal(compiled[:, COL[name]], python[:, COL[name]], err_msg=name, strict=True)


def _with_program(exp: StepExperiment, program: Program) -> ClosedLoop:
    """build_loop's twin, controller and strain reference driven by another force program."""
    base = build_loop(exp)
    n = int(round(program.duration_s / base.period_s))
    return ClosedLoop(base.rig, base.controller, program, Ring(n), base.strain)


@pytest.mark.parametrize("model_error", [0.0, 0.2])
@pytest.mark.parametrize("kind", [k for k in ControllerKind if k.is_paper])
def test_step_with_preload_and_noise_is_bit_identical(kind: ControllerKind, model_error: float) -> None:
    exp = StepExperiment(controller=kind, model_error=model_error, duration_s=2.5, step_at_s=1.0,
                         step_n=0.5e-6, preload_n=1e-6, force_noise_n=5e-9, seed=7)
    python = run_offline(build_loop(exp))
    compiled = fastsim.run_compiled(build_loop(exp))
    _assert_same_rows(python, compiled)
    f = compiled[:, COL["f_n"]]
    # Not a trivial record: noisy, held near the preload before the step, and the step shows.
    assert 1e-9 < np.std(np.diff(f[:900])) < 2e-8
    before, after = np.mean(f[800:1000]), np.mean(f[-200:])
    assert abs(before - 1e-6) < 0.1e-6
    assert 0.3e-6 < after - before < 0.6e-6
    if kind is ControllerKind.TWO_DOF_MEC:
        assert np.any(compiled[:, COL["f_cmp_n"]] != 0.0)


@pytest.mark.parametrize("kind", [k for k in ControllerKind if k.is_paper])
def test_sine_program_is_bit_identical(kind: ControllerKind) -> None:
    """DMA-like program: preload hold, two frequencies with a rest between (libm sin in both paths)."""
    exp = StepExperiment(controller=kind, model_error=0.2, seed=3)
    program = sine(2e-6, 0.5e-6, [5.0, 23.0], [3, 5], preload_s=0.2, rest_s=0.1)
    loop = _with_program(exp, program)
    python = run_offline(loop)
    compiled = fastsim.run_compiled(_with_program(exp, program))
    _assert_same_rows(python, compiled)
    r = compiled[:, COL["f_cmd_n"]]
    assert np.max(r) == pytest.approx(2.5e-6, rel=1e-3) and np.min(r) == pytest.approx(1.5e-6, rel=1e-3)


@pytest.mark.parametrize("kind", [k for k in ControllerKind if k.is_paper])
def test_ramps_into_both_travel_limits_are_bit_identical(kind: ControllerKind) -> None:
    """Ramps (one of zero length) down into the lower travel end and up past the upper one: clamps and anti-windup."""
    exp = StepExperiment(controller=kind, model_error=0.2, seed=11)
    program = Program([
        Hold(0.0, 0.1), Ramp(0.0, -10e-6, 0.3), Hold(-10e-6, 0.6), Ramp(-10e-6, 1e-6, 0.0),
        Ramp(1e-6, 40e-6, 0.6), Hold(40e-6, 1.2),
    ])
    python = run_offline(_with_program(exp, program))
    compiled = fastsim.run_compiled(_with_program(exp, program))
    _assert_same_rows(python, compiled)
    u = compiled[:, COL["x_p_cmd_m"]]
    lim = exp.twin.limits
    assert np.min(u) == lim.x_min_m and np.max(u) == lim.x_max_m  # both clamps were hit


def test_creep_program_with_release_is_bit_identical() -> None:
    exp = StepExperiment(controller=ControllerKind.TWO_DOF_MEC, preload_n=0.5e-6, seed=5)
    program = creep(0.5e-6, 0.2, 3e-6, 0.05, 0.5, recovery_s=0.3)
    python = run_offline(_with_program(exp, program))
    compiled = fastsim.run_compiled(_with_program(exp, program))
    _assert_same_rows(python, compiled)


def test_noise_sequence_is_the_twins() -> None:
    """The kernel's noise equals what SimulatedRig.read adds, across a block boundary (2500 reads > 2 blocks)."""
    sensors = SensorParams(force_lsb_n=0.0, position_lsb_m=0.0)
    rig = build_loop(StepExperiment(twin=TwinParams(sensors=sensors), seed=4)).rig
    assert isinstance(rig, SimulatedRig) and isinstance(rig.plant, PaperPlant)
    plant = rig.plant
    fn, xn = fastsim.noise_sequence(rig.params, 2500)
    for i in range(2500):
        f, x = rig.read()
        assert (f, x) == (plant.force_n + fn[i], plant.x_p_m + xn[i])
    assert np.std(fn) == pytest.approx(3e-9, rel=0.1)


def test_simulate_uses_the_kernel_and_matches_the_python_engine(monkeypatch: pytest.MonkeyPatch) -> None:
    exp = StepExperiment(controller=ControllerKind.TWO_DOF_MEC, model_error=0.2, duration_s=1.0, step_at_s=0.5)
    python = simulate(exp.model_copy(update={"engine": "python"}))

    def _no_python(loop: ClosedLoop) -> np.ndarray:
        raise AssertionError("simulate fell back to run_offline")

    monkeypatch.setattr(fastsim, "run_offline", _no_python)
    compiled = simulate(exp)
    _assert_same_rows(python.rows, compiled.rows)
    assert compiled.metrics == python.metrics


def test_realistic_twin_falls_back_to_python() -> None:
    exp = StepExperiment(controller=ControllerKind.TWO_DOF_MEC, twin=TwinParams(fibril_model="realistic"),
                         duration_s=1.0, step_at_s=0.5)
    reason = fastsim.ineligible_reason(build_loop(exp))
    assert reason is not None and "FibrilPlant" in reason
    with pytest.raises(ValueError, match="cannot run this loop"):
        fastsim.run_compiled(build_loop(exp))
    res = simulate(exp)  # engine "compiled": falls back
    _assert_same_rows(run_offline(build_loop(exp)), res.rows)
    assert abs(np.mean(res.column("f_n")[-100:]) - 0.5e-6) < 0.05e-6


def test_loop_with_limit_monitor_falls_back_to_python() -> None:
    exp = StepExperiment(duration_s=1.0, step_at_s=0.5)

    def loop() -> ClosedLoop:
        base = build_loop(exp)
        lim = exp.twin.limits
        monitor = LimitMonitor(SafetyLimits(force_max_n=0.3e-6, x_min_m=lim.x_min_m, x_max_m=lim.x_max_m), base.period_s)
        return ClosedLoop(base.rig, base.controller, base.program, base.ring, base.strain, monitor=monitor)

    assert "monitor" in (fastsim.ineligible_reason(loop()) or "")
    rows = fastsim.run(loop())
    _assert_same_rows(run_offline(loop()), rows)
    assert len(rows) < 1000  # the monitor stopped the test at its force limit, which the kernel does not check


def test_a_new_process_loads_the_kernel_from_the_cache() -> None:
    """cache=True: after this process compiled (and saved) the kernel, another one loads it instead of compiling."""
    code = (
        "import json, app.fastsim as f; s = f.compile_kernel(); st = f._kernel().stats; "
        "print(json.dumps({'hits': sum(st.cache_hits.values()), 'misses': sum(st.cache_misses.values()), 's': s}))"
    )
    out = subprocess.run([sys.executable, "-W", "error", "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120, check=True)
    doc = json.loads(out.stdout)
    assert (doc["hits"], doc["misses"]) == (1, 0), doc


def test_cli_engines_print_the_same_document(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """`fibril simulate --engine python` and the default compiled engine report the same figures."""
    args = ["simulate", "--json", "--duration", "1.0", "--step-at", "0.5", "--model-error", "0.2", "--preload-uN", "1"]
    assert main([*args, "--engine", "python"]) == 0
    python = json.loads(capsys.readouterr().out)
    calls: list[str] = []
    real = fastsim.run_compiled
    monkeypatch.setattr(fastsim, "run_compiled", lambda loop: calls.append(loop.controller.kind.value) or real(loop))
    assert main(args) == 0
    compiled = json.loads(capsys.readouterr().out)
    assert calls == ["fb", "2dof", "2dof-mec"]
    assert compiled == python
    assert python["runs"][2]["metrics"]["rise_time_s"] < 0.05  # a real step response, not an empty document
