"""The paper's simulation claims (Sec. IV), computed on the twin with its default sensor noise.

Case 1 (no modeling error): the feed-forward makes both 2-DOF variants reach the step far sooner
than FB only. Case 2 (20 % modeling error): the 2-DOF w/o MEC overshoots more than the MEC, and
the MEC has the smallest steady-state error and settling time of the three.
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
    c2 = cases["Case 2"]
    assert c2[TWO].overshoot_n is not None and c2[MEC].overshoot_n is not None
    assert c2[TWO].overshoot_n > 2 * c2[MEC].overshoot_n
    # The overshoot comes from the modeling error: without it the 2-DOF overshoots less.
    assert cases["Case 1"][TWO].overshoot_n < c2[TWO].overshoot_n  # type: ignore[operator]


def test_case2_mec_has_the_smallest_steady_state_error_and_settling_time(cases: dict[str, dict[ControllerKind, StepMetrics]]) -> None:
    c2 = cases["Case 2"]
    sse = {k: abs(m.steady_state_error_n) for k, m in c2.items()}
    assert min(sse, key=sse.__getitem__) is MEC
    settle = {k: m.settling_time_2pct_s for k, m in c2.items()}
    assert settle[MEC] is not None
    for kind in (FB, TWO):
        assert settle[kind] is None or settle[MEC] < settle[kind]  # type: ignore[operator]
