"""The paper's simulation claims (Sec. IV), computed on the twin with its default sensor noise.

Case 1 (no modeling error): the feed-forward makes both 2-DOF variants reach the step far sooner
than FB only. Case 2 (20 % modeling error): the 2-DOF w/o MEC overshoots more than the MEC, and
the MEC has the smallest steady-state error and settling time of the three.

The paper's Table 3 is smoothed-style (overshoot relative to the response's own final value, on a
moving average), so its orderings are checked on `StepMetrics.smoothed`. The honest figures (raw
force against the command) keep some and not others: the MEC still settles first, and is the
only one inside the ±5 % band around the command at the end; but both 2-DOF variants put a
2–3 ms feed-forward spike of 10–20 % of the step on the fibril, the MEC's no smaller than the
2-DOF w/o MEC's, which the 10 ms average hides.
"""

from __future__ import annotations

import pytest

from app.simulation import StepExperiment, paper_cases
from controller import ControllerKind, StepMetrics

FB, TWO, MEC = ControllerKind.FB, ControllerKind.TWO_DOF, ControllerKind.TWO_DOF_MEC


def _cases(seed: int) -> dict[str, dict[ControllerKind, StepMetrics]]:
    return {
        name: {r.experiment.controller: r.metrics for r in results}
        for name, results in paper_cases(StepExperiment(seed=seed))
    }


@pytest.fixture(scope="module", params=[0, 1, 2])
def cases(request: pytest.FixtureRequest) -> dict[str, dict[ControllerKind, StepMetrics]]:
    return _cases(request.param)


def test_the_paper_cases_are_the_papers(cases: dict[str, dict[ControllerKind, StepMetrics]]) -> None:
    assert list(cases) == ["Case 1", "Case 2"]
    for metrics in cases.values():
        assert set(metrics) == {FB, TWO, MEC}
        for m in metrics.values():
            assert m.step_n == pytest.approx(0.5e-6)  # 0.5 µN at 2.0 s


def test_case1_two_dof_variants_reach_90_percent_far_sooner_than_fb(cases: dict[str, dict[ControllerKind, StepMetrics]]) -> None:
    c1 = cases["Case 1"]
    t_fb = c1[FB].time_to_90pct_s
    assert t_fb is not None
    for kind in (TWO, MEC):
        t = c1[kind].time_to_90pct_s
        assert t is not None
        assert t < 0.1 * t_fb


def test_case2_two_dof_without_mec_overshoots_more_than_mec(cases: dict[str, dict[ControllerKind, StepMetrics]]) -> None:
    """The paper's overshoot (Table 3): smoothed over 10 ms, relative to the response's final value."""
    c2 = cases["Case 2"]
    two, mec = c2[TWO].smoothed.overshoot_n, c2[MEC].smoothed.overshoot_n
    assert two is not None and mec is not None
    assert two > 2 * mec
    # The overshoot comes from the modeling error: without it the 2-DOF overshoots less.
    assert cases["Case 1"][TWO].smoothed.overshoot_n < two  # type: ignore[operator]


def test_the_feed_forward_spike_that_the_smoothed_overshoot_hides(cases: dict[str, dict[ControllerKind, StepMetrics]]) -> None:
    """Raw, against the command: both 2-DOF variants overshoot 10–20 % for a few ticks; FB only never passes the command."""
    for case in cases.values():
        assert case[FB].overshoot_n == 0.0
        for kind in (TWO, MEC):
            pct = case[kind].overshoot_pct
            assert pct is not None and 10.0 < pct < 20.0
        # The MEC's spike is more than twice what its 10 ms average shows.
        assert case[MEC].overshoot_n > 2 * case[MEC].smoothed.overshoot_n  # type: ignore[operator]
        assert case[MEC].smoothed.window_s == pytest.approx(0.011)


def test_case2_mec_has_the_smallest_steady_state_error_and_settling_time(cases: dict[str, dict[ControllerKind, StepMetrics]]) -> None:
    c2 = cases["Case 2"]
    sse = {k: abs(c2[k].steady_state_error_n) for k in (FB, TWO, MEC)}
    assert min(sse, key=sse.__getitem__) is MEC
    settle = {k: c2[k].smoothed.settling_time_2pct_s for k in (FB, TWO, MEC)}  # the paper's 2 % figure
    assert settle[MEC] is not None
    for kind in (FB, TWO):
        assert settle[kind] is None or settle[MEC] < settle[kind]  # type: ignore[operator]


def test_only_the_mec_settles_in_the_band_around_the_command(cases: dict[str, dict[ControllerKind, StepMetrics]]) -> None:
    """Raw force against the command, band ±5 % of the step (25 nN > 3σ of the 3 nN noise): the MEC within
    10 ms in both cases; FB only and 2-DOF w/o MEC end outside it (a steady error of 30–90 nN: the creep the PI
    lags behind, and FB only's slow rise)."""
    for case in cases.values():
        mec = case[MEC]
        assert mec.settling_band_n == pytest.approx(0.05 * 0.5e-6)
        assert mec.settling_time_s is not None and mec.settling_time_s < 0.01
        for kind in (FB, TWO):
            assert case[kind].settling_time_s is None
            assert abs(case[kind].steady_state_error_n) > case[kind].settling_band_n
