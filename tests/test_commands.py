"""Force-command programs: step, creep, sine, ramp values and phases; vectorised equals scalar."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import Hold, Program, Ramp, Sine, creep, ramp, sine, step


def _scalar(program: Program, t: np.ndarray) -> np.ndarray:
    return np.array([program.value(float(x)) for x in t])


def test_step_holds_preload_then_steps() -> None:
    p = step(preload_n=0.5e-6, step_n=0.5e-6, step_at_s=2.0, duration_s=4.0)
    assert p.duration_s == 4.0
    assert p.value(0.0) == 0.5e-6
    assert p.value(1.999) == 0.5e-6
    assert p.value(2.0) == 1.0e-6
    assert p.value(3.5) == 1.0e-6
    assert p.value(10.0) == 1.0e-6  # after the end it holds the last value
    assert [p.phase(t) for t in (0.0, 2.0, 4.0)] == ["preload", "step hold", "done"]
    assert [p.phase_index(t) for t in (0.0, 2.5, 5.0)] == [0, 1, 2]


def test_step_at_must_lie_in_the_test() -> None:
    with pytest.raises(ValueError):
        step(0.0, 1e-6, 5.0, 4.0)


def test_creep_ramps_holds_releases_and_recovers() -> None:
    p = creep(preload_n=0.2e-6, preload_s=1.0, hold_n=1.2e-6, ramp_s=0.1, hold_s=5.0, recovery_s=3.0, release_s=0.2)
    assert p.duration_s == pytest.approx(1.0 + 0.1 + 5.0 + 0.2 + 3.0)
    assert p.value(0.5) == 0.2e-6
    assert p.value(1.05) == pytest.approx(0.7e-6)  # half way up the load ramp
    assert p.value(3.0) == 1.2e-6
    assert p.value(6.2) == pytest.approx(0.7e-6)  # half way down the release
    assert p.value(8.0) == 0.2e-6
    assert [p.phase(t) for t in (0.5, 1.05, 3.0, 6.2, 8.0)] == ["preload", "load", "creep hold", "release", "recovery"]
    no_recovery = creep(0.2e-6, 1.0, 1.2e-6, 0.1, 5.0)
    assert [s.name for s in no_recovery.segments] == ["preload", "load", "creep hold"]


def test_sine_runs_whole_cycles_at_each_frequency() -> None:
    p = sine(mean_n=1e-6, amplitude_n=0.2e-6, frequencies_hz=[1.0, 10.0], cycles=[2, 5], preload_s=1.0, rest_s=0.5)
    assert p.duration_s == pytest.approx(1.0 + 2.0 + 0.5 + 0.5)
    assert p.value(0.5) == 1e-6
    assert p.value(1.25) == pytest.approx(1.2e-6)  # quarter period of 1 Hz: the crest
    assert p.value(1.75) == pytest.approx(0.8e-6)
    assert p.value(3.25) == 1e-6  # the rest between frequencies
    assert p.value(3.5 + 0.025) == pytest.approx(1.2e-6)  # quarter period of 10 Hz
    assert p.value(p.duration_s) == 1e-6  # ends at the mean
    assert [p.phase(t) for t in (0.5, 1.25, 3.25, 3.6)] == ["preload", "sine 1 Hz", "rest", "sine 10 Hz"]
    with pytest.raises(ValueError):
        sine(1e-6, 0.1e-6, [1.0, 2.0], [3])


def test_ramp_at_a_rate_to_a_force() -> None:
    p = ramp(start_n=0.1e-6, rate_n_per_s=0.5e-6, end_n=2.1e-6, preload_s=1.0)
    assert p.duration_s == pytest.approx(1.0 + 4.0)
    assert p.value(0.5) == 0.1e-6
    assert p.value(3.0) == pytest.approx(0.1e-6 + 0.5e-6 * 2.0)
    assert p.value(6.0) == pytest.approx(2.1e-6)
    with pytest.raises(ValueError):
        ramp(0.0, 0.0, 1e-6)


def test_program_validation() -> None:
    with pytest.raises(ValueError):
        Program([])
    with pytest.raises(ValueError):
        Program([Hold(0.0, -1.0)])
    with pytest.raises(ValueError):
        Program([Hold(0.0, math.inf)])


def test_scalar_calls_in_any_order_agree_with_forward_calls() -> None:
    p = creep(0.2e-6, 1.0, 1.2e-6, 0.1, 5.0, recovery_s=3.0)
    t = np.linspace(0, 10, 1001)
    forward = _scalar(p, t)
    backward = _scalar(p, t[::-1])[::-1]
    assert np.array_equal(forward, backward)


@pytest.mark.parametrize(
    "program",
    [
        step(0.3e-6, 0.5e-6, 2.0, 4.0),
        creep(0.2e-6, 1.0, 1.2e-6, 0.1, 5.0, recovery_s=3.0),
        sine(1e-6, 0.2e-6, [1.0, 7.0, 20.0], 3, preload_s=0.5, rest_s=0.25),
        ramp(0.1e-6, 0.5e-6, 2.1e-6, preload_s=1.0),
        Program([Ramp(0.0, 1e-6, 0.0, "jump"), Sine(1e-6, 1e-7, 2.0, 1), Hold(0.0, 1.0)]),
    ],
)
def test_vectorised_values_equal_scalar_values(program: Program) -> None:
    rng = np.random.default_rng(11)
    t = np.concatenate([rng.uniform(-0.5, program.duration_s + 1.0, 500), np.asarray(program.starts)])
    np.testing.assert_allclose(program.values(t), _scalar(program, t), rtol=1e-13, atol=1e-22)
