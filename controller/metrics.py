"""Step-response metrics of a force step, measured from the preload (paper Tables 2–3).

Definitions (following MATLAB's `stepinfo` defaults, but relative to the step from the preload
rather than from zero):

- y_init: mean response over the last `pre_window_s` before the step (the preload reached);
  y_final: mean over the last 10 % of the record; Δ = y_final − y_init.
- rise time: 10 % → 90 % of Δ, crossings interpolated linearly between ticks;
  time to 90 %: from the step to the first 90 % crossing.
- overshoot: (y_peak − y_final), in N and as a percentage of |Δ|; 0 when the response never
  passes y_final.
- settling time (2 % and 5 %): from the step to the last time the response is outside
  |y − y_final| ≤ band·|Δ|; `None` if it is still outside in the last 10 % of the record.
- steady-state error: r_final − y_final.
- transient window: [t_step, t_step + transient_s); steady window: the last `steady_s` of the
  record. In each, the mean absolute force error |f_cmd − f| and its variance (Table 2).
- IAE: Σ|f_cmd − f|·T_s from the step to the end.

Overshoot, rise and settling use the response smoothed by a centred moving average of
`smooth_s`, rounded to an odd number of ticks (sensor noise would otherwise define the settling
time); error statistics use the raw response. All inputs and outputs are SI (N, s).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class WindowError:
    """Mean absolute value [N] and variance [N²] of the force error in a window."""

    mean_abs_error_n: float
    variance_n2: float


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures in SI units; None where a figure does not exist."""

    step_n: float
    y_init_n: float
    y_final_n: float
    overshoot_n: float | None
    overshoot_pct: float | None
    rise_time_s: float | None
    time_to_90pct_s: float | None
    settling_time_2pct_s: float | None
    settling_time_5pct_s: float | None
    steady_state_error_n: float
    transient: WindowError
    steady: WindowError
    iae_n_s: float

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def _smooth(y: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    if n <= 1:
        return y
    kernel = np.ones(n) / n
    pad = n // 2
    padded = np.concatenate([np.full(pad, y[0]), y, np.full(n - 1 - pad, y[-1])])
    return np.convolve(padded, kernel, mode="valid")


def _first_crossing(t: NDArray[np.float64], s: NDArray[np.float64], level: float) -> float | None:
    """First time the normalised response s reaches `level`, interpolated between ticks."""
    above = np.nonzero(s >= level)[0]
    if above.size == 0:
        return None
    i = int(above[0])
    if i == 0:
        return float(t[0])
    s0, s1 = s[i - 1], s[i]
    frac = (level - s0) / (s1 - s0) if s1 != s0 else 0.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _settling(t: NDArray[np.float64], y: NDArray[np.float64], y_final: float, band: float, t_step: float) -> float | None:
    outside = np.nonzero(np.abs(y - y_final) > band)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last >= len(t) - max(1, len(t) // 10):
        return None
    return float(t[last + 1] - t_step)


def _window_error(e: NDArray[np.float64]) -> WindowError:
    if e.size == 0:
        return WindowError(float("nan"), float("nan"))
    return WindowError(float(np.mean(np.abs(e))), float(np.var(e)))


def step_metrics(
    t_s: NDArray[np.float64],
    f_n: NDArray[np.float64],
    f_cmd_n: NDArray[np.float64],
    step_at_s: float,
    *,
    pre_window_s: float = 0.2,
    transient_s: float = 0.5,
    steady_s: float = 0.5,
    smooth_s: float = 0.01,
) -> StepMetrics:
    """Metrics of the force response `f_n` to the step in `f_cmd_n` at `step_at_s`."""
    t = np.asarray(t_s, float)
    f = np.asarray(f_n, float)
    r = np.asarray(f_cmd_n, float)
    if not (t.shape == f.shape == r.shape) or t.ndim != 1:
        raise ValueError("t_s, f_n and f_cmd_n must be 1-D arrays of one length")
    period = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    pre = (t < step_at_s) & (t >= step_at_s - pre_window_s)
    post = t >= step_at_s
    if not pre.any() or post.sum() < 10:
        raise ValueError("the record needs samples before the step and at least 10 after it")
    # An odd length keeps the moving average centred on its tick (an even one lags half a period).
    n_smooth = max(1, int(round(smooth_s / period))) | 1
    y = _smooth(f, n_smooth)
    y_init = float(np.mean(f[pre]))
    tp, yp = t[post], y[post]
    tail = max(1, tp.size // 10)
    y_final = float(np.mean(f[post][-tail:]))
    r_final = float(np.mean(r[post][-tail:]))
    step = r_final - float(np.mean(r[pre]))
    delta = y_final - y_init
    e = r - f

    rise = t90 = over_n = over_pct = s2 = s5 = None
    if delta != 0.0:
        s = (yp - y_init) / delta
        t10 = _first_crossing(tp, s, 0.1)
        t90_abs = _first_crossing(tp, s, 0.9)
        if t10 is not None and t90_abs is not None:
            rise = t90_abs - t10
        if t90_abs is not None:
            t90 = t90_abs - step_at_s
        peak = float(np.max(yp) if delta > 0 else np.min(yp))
        over_n = max(0.0, (peak - y_final) * np.sign(delta))
        over_pct = 100.0 * over_n / abs(delta)
        s2 = _settling(tp, yp, y_final, 0.02 * abs(delta), step_at_s)
        s5 = _settling(tp, yp, y_final, 0.05 * abs(delta), step_at_s)

    transient = (t >= step_at_s) & (t < step_at_s + transient_s)
    steady = t >= t[-1] - steady_s + period / 2
    return StepMetrics(
        step_n=step,
        y_init_n=y_init,
        y_final_n=y_final,
        overshoot_n=over_n,
        overshoot_pct=over_pct,
        rise_time_s=rise,
        time_to_90pct_s=t90,
        settling_time_2pct_s=s2,
        settling_time_5pct_s=s5,
        steady_state_error_n=r_final - y_final,
        transient=_window_error(e[transient]),
        steady=_window_error(e[steady]),
        iae_n_s=float(np.sum(np.abs(e[post])) * period),
    )
