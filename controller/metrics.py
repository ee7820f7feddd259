"""Step-response metrics of a force step, measured from the preload (paper Tables 2–3).

Two sets of figures. The primary ones are honest about what the fibril felt: they use the raw
force, tick by tick, against the force command. The smoothed ones are the paper's Table 3 style
(MATLAB `stepinfo`-like, relative to the response's own final value, on a moving average) and
are kept, clearly labelled, for the paper's tables.

Common to both:

- y_init: mean force over the last `pre_window_s` before the step (the preload reached);
  y_final: mean force over the last 10 % of the record; r_final: mean command over the same
  ticks; Δr = r_final − (mean command over the pre-step window), the commanded step.
- rise time: 10 % → 90 % of Δ = y_final − y_init, on the smoothed force, crossings interpolated
  linearly between ticks; time to 90 %: from the step to the first 90 % crossing.
- steady-state error: r_final − y_final.
- transient window: [t_step, t_step + transient_s); steady window: the last `steady_s` of the
  record. In each, the mean absolute force error |f_cmd − f| and its variance (Table 2).
- IAE: Σ|f_cmd − f|·T_s from the step to the end.

Primary (raw force, against the command):

- overshoot: the raw peak of the force beyond r_final after the step, in the step's direction:
  max(0, max(f − r_final)) for Δr > 0, max(0, max(r_final − f)) for Δr < 0; in N and as a
  percentage of |Δr|. A 2–3 ms spike counts in full. None when Δr = 0.
- noise σ: `noise_std_n` if given, else estimated from the pre-step window as
  std(diff(f))/√2 (white noise survives the difference, a slow drift does not).
- settling band: max(0.05·|Δr|, 3σ), so that sensor noise alone cannot keep a response out.
- settling time: from the step to the first tick after the last excursion of |f − f_cmd|
  beyond the band (the command tick by tick). With σ > 0 an excursion counts only when at least
  2 consecutive ticks are outside (two white-noise samples beyond 3σ in a row: ~7e-6 per tick);
  with σ = 0 a single tick counts. None if the response is outside the band, by that rule, at
  the end of the record, i.e. in its last 10 % (the ticks that define the final value): it
  never settles. (A response that only enters the band in its last ticks, an oscillation
  passing through it or noise hovering at its edge, has not shown that it settled.)

Smoothed (`smoothed`, the paper's Table 3 style): the force smoothed by a centred moving average
of `smooth_s`, rounded to an odd number of ticks (11 ticks = 11 ms at 1 kHz; `window_s` is the
window actually used):

- overshoot: (y_peak − y_final) on the smoothed force, in N and as a percentage of |Δ|; 0 when
  it never passes y_final, None when Δ = 0.
- settling time (2 % and 5 %): from the step to the last time the smoothed force is outside
  |y − y_final| ≤ band·|Δ|; None if it is still outside in the last 10 % of the record.

All inputs and outputs are SI (N, s).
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
class SmoothedStepMetrics:
    """The paper's Table 3 style figures: on the force smoothed over `window_s`, relative to y_final."""

    window_s: float
    overshoot_n: float | None
    overshoot_pct: float | None
    settling_time_2pct_s: float | None
    settling_time_5pct_s: float | None


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures in SI units; None where a figure does not exist.

    overshoot and settling are the raw force against the command; `smoothed` holds the paper's
    moving-average figures.
    """

    step_n: float
    y_init_n: float
    y_final_n: float
    overshoot_n: float | None
    overshoot_pct: float | None
    rise_time_s: float | None
    time_to_90pct_s: float | None
    settling_time_s: float | None
    settling_band_n: float
    noise_std_n: float
    steady_state_error_n: float
    transient: WindowError
    steady: WindowError
    iae_n_s: float
    smoothed: SmoothedStepMetrics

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
    """Smoothed settling: after the last tick outside |y − y_final| ≤ band; None if that is in the last 10 %."""
    outside = np.nonzero(np.abs(y - y_final) > band)[0]
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last >= len(t) - max(1, len(t) // 10):
        return None
    return float(t[last + 1] - t_step)


def _settling_vs_command(t: NDArray[np.float64], e: NDArray[np.float64], band: float, t_step: float,
                         min_run: int) -> float | None:
    """Raw settling: after the last run of at least `min_run` ticks with |e| > band; None if that is in the last 10 %."""
    outside = np.abs(e) > band
    if min_run > 1:
        runs = outside[: outside.size - min_run + 1].copy()
        for k in range(1, min_run):
            runs &= outside[k: outside.size - min_run + 1 + k]
        starts = np.nonzero(runs)[0]
        if starts.size == 0:
            return 0.0
        last = int(starts[-1]) + min_run - 1
    else:
        idx = np.nonzero(outside)[0]
        if idx.size == 0:
            return 0.0
        last = int(idx[-1])
    if last >= len(t) - max(1, len(t) // 10):
        return None
    return float(t[last + 1] - t_step)


def _noise_std(f_pre: NDArray[np.float64]) -> float:
    """White-noise σ of the pre-step force: std(diff(f))/√2 (a slow drift hardly moves it); 0 below 3 samples."""
    if f_pre.size < 3:
        return 0.0
    return float(np.std(np.diff(f_pre)) / np.sqrt(2.0))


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
    noise_std_n: float | None = None,
) -> StepMetrics:
    """Metrics of the force response `f_n` to the step in `f_cmd_n` at `step_at_s`.

    `noise_std_n`: the force sensor's noise σ [N] for the settling band; None estimates it from
    the pre-step window.
    """
    t = np.asarray(t_s, float)
    f = np.asarray(f_n, float)
    r = np.asarray(f_cmd_n, float)
    if not (t.shape == f.shape == r.shape) or t.ndim != 1:
        raise ValueError("t_s, f_n and f_cmd_n must be 1-D arrays of one length")
    if noise_std_n is not None and not (np.isfinite(noise_std_n) and noise_std_n >= 0):
        raise ValueError("noise_std_n must be a finite σ ≥ 0 (or None to estimate it)")
    period = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    pre = (t < step_at_s) & (t >= step_at_s - pre_window_s)
    post = t >= step_at_s
    if not pre.any() or post.sum() < 10:
        raise ValueError("the record needs samples before the step and at least 10 after it")
    # An odd length keeps the moving average centred on its tick (an even one lags half a period).
    n_smooth = max(1, int(round(smooth_s / period))) | 1
    y = _smooth(f, n_smooth)
    y_init = float(np.mean(f[pre]))
    tp, yp, fp, rp = t[post], y[post], f[post], r[post]
    tail = max(1, tp.size // 10)
    y_final = float(np.mean(fp[-tail:]))
    r_final = float(np.mean(rp[-tail:]))
    step = r_final - float(np.mean(r[pre]))
    delta = y_final - y_init
    e = r - f

    # Raw force against the command.
    over_n = over_pct = None
    if step != 0.0:
        over_n = max(0.0, float(np.max((fp - r_final) * np.sign(step))))
        over_pct = 100.0 * over_n / abs(step)
    sigma = _noise_std(f[pre]) if noise_std_n is None else float(noise_std_n)
    band = max(0.05 * abs(step), 3.0 * sigma)
    settle = _settling_vs_command(tp, e[post], band, step_at_s, 2 if sigma > 0 else 1)

    # The smoothed force against its own final value (the paper's Table 3).
    rise = t90 = s_over_n = s_over_pct = s2 = s5 = None
    if delta != 0.0:
        s = (yp - y_init) / delta
        t10 = _first_crossing(tp, s, 0.1)
        t90_abs = _first_crossing(tp, s, 0.9)
        if t10 is not None and t90_abs is not None:
            rise = t90_abs - t10
        if t90_abs is not None:
            t90 = t90_abs - step_at_s
        peak = float(np.max(yp) if delta > 0 else np.min(yp))
        s_over_n = max(0.0, float((peak - y_final) * np.sign(delta)))
        s_over_pct = 100.0 * s_over_n / abs(delta)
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
        settling_time_s=settle,
        settling_band_n=band,
        noise_std_n=sigma,
        steady_state_error_n=r_final - y_final,
        transient=_window_error(e[transient]),
        steady=_window_error(e[steady]),
        iae_n_s=float(np.sum(np.abs(e[post])) * period),
        smoothed=SmoothedStepMetrics(
            window_s=round(n_smooth * period, 9),  # 11 ticks of 1 ms: 0.011, not 0.010999999999998789
            overshoot_n=s_over_n,
            overshoot_pct=s_over_pct,
            settling_time_2pct_s=s2,
            settling_time_5pct_s=s5,
        ),
    )
