"""Step analysis: the force step-response metrics (`controller.step_metrics`) plus the strain response.

The metrics (`force_step_metrics`, the only place a run's step figures are made) are overshoot and
settling of the raw force against the command, and the paper's smoothed figures under
`metrics["smoothed"]`.

Strain ε = (X − X_0)/L0 with X = x_p − F/K_c and X_0 its value at the record's first sample (the
zero reference). Reported: the strain at the preload (mean over the pre-step window) and at the
end (mean of the last 10 % of the record), the stress step Δσ = ΔF/A, the strain step Δε, the
secant modulus Δσ/Δε, the time from the step to 90 % of Δε, and the strain rate over the last
`rate_fraction` of the record (creep under the step hold).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from controller import Program, StepMetrics, step_metrics

from ._common import ANALYSIS_VERSION, AnalysisError, as_arrays, check_geometry, elongation_m, to_jsonable


def step_time_s(program: Program) -> float:
    """Start [s] of the first segment whose force command jumps from the previous one's end."""
    for i in range(1, len(program.segments)):
        prev, seg = program.segments[i - 1], program.segments[i]
        if seg.at(0.0) != prev.end_value():
            return program.starts[i]
    raise AnalysisError("the program has no force step")


def force_step_metrics(t_s: ArrayLike, f_n: ArrayLike, program: Program, pre_window_s: float = 0.2,
                       **metric_options: float) -> StepMetrics:
    """The force figures of a step against the program's command: the one place a run's step metrics are made."""
    t, f = np.asarray(t_s, dtype=np.float64), np.asarray(f_n, dtype=np.float64)
    return step_metrics(t, f, program.values(t), step_time_s(program), pre_window_s=pre_window_s, **metric_options)


@dataclass(frozen=True)
class StepResult:
    """Force step metrics and the strain response (SI units)."""

    analysis_version: str
    diameter_m: float
    length_m: float
    area_m2: float
    kc_n_per_m: float
    step_at_s: float
    metrics: dict[str, Any]
    """`controller.StepMetrics` as a dict."""
    stress_step_pa: float
    strain_init: float
    strain_final: float
    strain_step: float
    secant_modulus_pa: float | None
    strain_time_to_90pct_s: float | None
    strain_rate_end_per_s: float

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = to_jsonable(self)
        return out


def analyze_step(
    t_s: ArrayLike,
    f_n: ArrayLike,
    x_p_m: ArrayLike,
    program: Program,
    *,
    diameter_m: float,
    length_m: float,
    kc_n_per_m: float,
    rate_fraction: float = 0.3,
    pre_window_s: float = 0.2,
    **metric_options: float,
) -> StepResult:
    """Step metrics of the force and the strain response for a step program (e.g. `controller.step`)."""
    t, f, x = as_arrays(t_s, f_n, x_p_m)
    area = check_geometry(diameter_m, length_m, kc_n_per_m)
    t_step = step_time_s(program)
    m = force_step_metrics(t, f, program, pre_window_s=pre_window_s, **metric_options)
    x_el = elongation_m(f, x, kc_n_per_m)
    pre = (t < t_step) & (t >= t_step - pre_window_s)
    post = t >= t_step
    eps = (x_el - x_el[0]) / length_m
    eps_init = float(np.mean(eps[pre]))
    tail = max(1, int(np.count_nonzero(post)) // 10)
    eps_final = float(np.mean(eps[post][-tail:]))
    d_eps = eps_final - eps_init
    d_sigma = m.step_n / area
    t90 = None
    if d_eps != 0.0:
        reached = np.nonzero((eps[post] - eps_init) / d_eps >= 0.9)[0]
        if reached.size:
            t90 = float(t[post][reached[0]] - t_step)
    tp = t[post]
    rate_sel = tp >= tp[-1] - rate_fraction * (tp[-1] - t_step)
    rate = float(np.polyfit(tp[rate_sel] - tp[rate_sel][0], eps[post][rate_sel], 1)[0]) if np.count_nonzero(rate_sel) >= 2 else float("nan")
    return StepResult(
        analysis_version=ANALYSIS_VERSION, diameter_m=diameter_m, length_m=length_m, area_m2=area,
        kc_n_per_m=kc_n_per_m, step_at_s=t_step, metrics=m.as_dict(), stress_step_pa=d_sigma,
        strain_init=eps_init, strain_final=eps_final, strain_step=d_eps,
        secant_modulus_pa=d_sigma / d_eps if d_eps != 0.0 else None,
        strain_time_to_90pct_s=t90, strain_rate_end_per_s=rate,
    )
