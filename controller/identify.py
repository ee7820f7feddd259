"""Identification at the preload: series stiffness, fibril stiffness and damping, and the piezo, from a short probe.

The probe (run by `controller.robust.AutoController`) holds the piezo command at its last value
and adds rectangular pulses of a known height δ, so the loop is open while it lasts. From the
ticks it records — measured piezo position q, command u, measured force f — two linear
least-squares fits give:

- the force path, quasi-static spring plus damper in series with the cantilever:

      f_i = k_s q_i + d_s (q_i − q_{i−1})/T + b + c·t_i

  (b an offset, c a slow drift from creep); the fibril stiffness follows from the two springs in
  series, 1/k_s = 1/K_c + 1/K_f, and its damping from the low-frequency expansion of
  K_c (K_f + D_f s)/(K_c + K_f + D_f s) ≈ k_s + s·D_f K_c²/(K_c + K_f)²;
- the piezo in its own closed loop, a second-order system held over each period:

      q_{i+1} = a₁ q_i + a₂ q_{i−1} + b₁ u_i + b₂ u_{i−1} + e

  exact for the ZOH-discretised second-order low-pass; its poles z give s = ln(z)/T, hence ω_n,
  ζ and the −3 dB bandwidth.

Standard uncertainties come from the residual variance and (XᵀX)⁻¹ of each fit (delta method for
derived figures). Everything is SI.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Identification:
    """What a probe found, with standard uncertainties (SI); `trusted` says whether the loop may use it."""

    trusted: bool
    reason: str
    """why it is not trusted ("" when it is)."""
    series_stiffness_n_per_m: float | None
    series_stiffness_sd_n_per_m: float | None
    fibril_stiffness_n_per_m: float | None
    """None when the fibril is so much stiffer than the cantilever that the probe cannot resolve it."""
    fibril_stiffness_sd_n_per_m: float | None
    fibril_stiffness_min_n_per_m: float | None
    """a lower bound (two standard uncertainties) where the fibril stiffness itself is not resolved."""
    fibril_damping_ns_per_m: float | None
    fibril_damping_sd_ns_per_m: float | None
    piezo_trusted: bool
    piezo_natural_frequency_rad_s: float | None
    piezo_damping: float | None
    piezo_bandwidth_hz: float | None
    piezo_bandwidth_sd_hz: float | None
    piezo_dc_gain: float | None
    force_at_probe_n: float
    probe_force_peak_n: float
    """largest |f − force at the probe| while the probe ran [N]."""
    probe_amplitude_m: float
    """height of the last pulses [m]."""
    probe_ticks: int
    kc_n_per_m: float
    upper_bound_n_per_m: float | None = None
    """k_s + 2σ where only the precision test failed (the fit is significant): a safe, stiff-side nominal."""

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def bandwidth_hz(wn_rad_s: float, damping: float) -> float:
    """−3 dB bandwidth [Hz] of the low-pass ω_n²/(s² + 2ζω_n s + ω_n²)."""
    z2 = damping * damping
    return wn_rad_s * math.sqrt(1 - 2 * z2 + math.sqrt(4 * z2 * z2 - 4 * z2 + 2)) / (2 * math.pi)


def _lstsq(x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Least squares with scaled columns: (parameters, their covariance, residual std)."""
    scale = np.max(np.abs(x), axis=0)
    scale[scale == 0] = 1.0
    xs = x / scale
    theta, *_ = np.linalg.lstsq(xs, y, rcond=None)
    resid = y - xs @ theta
    dof = max(1, x.shape[0] - x.shape[1])
    s2 = float(resid @ resid) / dof
    try:
        cov = np.linalg.inv(xs.T @ xs) * s2
    except np.linalg.LinAlgError:
        cov = np.full((x.shape[1], x.shape[1]), np.inf)
    theta = theta / scale
    cov = cov / np.outer(scale, scale)
    return theta, cov, math.sqrt(s2)


def _piezo(q: NDArray[np.float64], u: NDArray[np.float64], period_s: float) -> tuple[float, float, float, float, float] | None:
    """(ω_n, ζ, bandwidth, bandwidth sd, DC gain) of the ARX fit, None if it has no stable second-order pair."""
    n = q.size
    if n < 8:
        return None
    x = np.column_stack([q[1:n - 1], q[0:n - 2], u[1:n - 1], u[0:n - 2], np.ones(n - 2)])
    y = q[2:n]
    theta, cov, _ = _lstsq(x, y)

    def figures(a1: float, a2: float) -> tuple[float, float, float] | None:
        disc = a1 * a1 + 4 * a2
        z1 = (a1 + cmath.sqrt(disc)) / 2
        z2 = (a1 - cmath.sqrt(disc)) / 2
        if not (0 < abs(z1) < 1 and 0 < abs(z2) < 1):
            return None
        s1, s2 = cmath.log(z1) / period_s, cmath.log(z2) / period_s
        wn = math.sqrt(abs(s1 * s2))
        zeta = -(s1 + s2).real / (2 * wn)
        if not (wn > 0 and zeta > 0):
            return None
        return wn, zeta, bandwidth_hz(wn, zeta)

    a1, a2 = float(theta[0]), float(theta[1])
    base = figures(a1, a2)
    if base is None:
        return None
    wn, zeta, bw = base
    # Delta method for the bandwidth's standard uncertainty.
    grad = np.zeros(2)
    for j, h in enumerate((1e-7 * max(abs(a1), 1e-3), 1e-7 * max(abs(a2), 1e-3))):
        da = [a1, a2]
        da[j] += h
        moved = figures(da[0], da[1])
        if moved is None:
            return None
        grad[j] = (moved[2] - bw) / h
    var = float(grad @ cov[:2, :2] @ grad)
    den = 1 - a1 - a2
    dc = float((theta[2] + theta[3]) / den) if den != 0 else math.inf
    return wn, zeta, bw, math.sqrt(var) if var >= 0 and math.isfinite(var) else math.inf, dc


_STEPS = 20
"""Without dithering noise, a probe must move the force by at least this many reading (ADC) steps."""
_STEPS_DITHERED = 4
"""With noise of at least half a step (or for the position), this many steps."""


def _resolution(x: NDArray[np.float64]) -> float:
    """Smallest non-zero difference between readings: the ADC step where readings are quantised, ~0 where not."""
    u = np.unique(x)
    if u.size < 2:
        return math.inf
    d = np.diff(u)
    d = d[d > 0]
    return float(np.min(d)) if d.size else math.inf


def identify(
    q_m: NDArray[np.float64],
    u_m: NDArray[np.float64],
    f_n: NDArray[np.float64],
    period_s: float,
    kc_n_per_m: float,
    *,
    force_at_probe_n: float,
    amplitude_m: float,
    trust_rel_uncertainty: float = 0.05,
    piezo_wn_rad_s: float | None = None,
) -> Identification:
    """Fit the probe's ticks (measured position q, command u, measured force f; one entry per tick)."""
    q = np.asarray(q_m, float)
    u = np.asarray(u_m, float)
    f = np.asarray(f_n, float)
    n = q.size
    peak = float(np.max(np.abs(f - force_at_probe_n))) if n else 0.0
    empty = dict(series_stiffness_n_per_m=None, series_stiffness_sd_n_per_m=None, fibril_stiffness_n_per_m=None,
                 fibril_stiffness_sd_n_per_m=None, fibril_stiffness_min_n_per_m=None, fibril_damping_ns_per_m=None,
                 fibril_damping_sd_ns_per_m=None, piezo_trusted=False, piezo_natural_frequency_rad_s=None,
                 piezo_damping=None, piezo_bandwidth_hz=None, piezo_bandwidth_sd_hz=None, piezo_dc_gain=None,
                 force_at_probe_n=force_at_probe_n, probe_force_peak_n=peak, probe_amplitude_m=amplitude_m,
                 probe_ticks=n, kc_n_per_m=kc_n_per_m)
    if n < 8 or not (np.all(np.isfinite(q)) and np.all(np.isfinite(f)) and np.all(np.isfinite(u))):
        return Identification(trusted=False, reason="the probe recorded too few finite ticks", **empty)  # type: ignore[arg-type]
    if float(np.ptp(q)) <= 0.0:
        return Identification(trusted=False, reason="the piezo did not move during the probe", **empty)  # type: ignore[arg-type]
    t = np.arange(n - 1, dtype=float) * period_s
    dq = (q[1:] - q[:-1]) / period_s
    x = np.column_stack([q[1:] - q[0], dq, np.ones(n - 1), t])
    theta, cov, f_resid = _lstsq(x, f[1:])
    ks, ds = float(theta[0]), float(theta[1])
    ks_sd = math.sqrt(max(0.0, float(cov[0, 0])))
    ds_sd = math.sqrt(max(0.0, float(cov[1, 1])))

    piezo = _piezo(q, u, period_s)
    piezo_ok = False
    if piezo is not None:
        wn, zeta, bw, bw_sd, dc = piezo
        plausible = piezo_wn_rad_s is None or 0.3 * piezo_wn_rad_s <= wn <= 3.0 * piezo_wn_rad_s
        piezo_ok = plausible and bw_sd <= 0.1 * bw and abs(dc - 1.0) <= 0.1 and zeta <= 2.0
        empty.update(piezo_natural_frequency_rad_s=wn, piezo_damping=zeta, piezo_bandwidth_hz=bw,
                     piezo_bandwidth_sd_hz=bw_sd, piezo_dc_gain=dc, piezo_trusted=piezo_ok)

    reason = ""
    f_res, q_res = _resolution(f), _resolution(q)
    q_span = float(np.ptp(q))
    # Noise of at least half a reading step dithers the quantisation, and the fit's own uncertainty then
    # tells; without it a change of a few steps can fit "exactly", so it must span many steps.
    f_steps = _STEPS_DITHERED if f_resid >= 0.5 * f_res else _STEPS
    if peak < f_steps * f_res:
        reason = (f"the probe's force change of {peak * 1e9:.3g} nN is within {f_steps} steps of the force reading's "
                  f"resolution ({f_res * 1e9:.3g} nN)")
    elif q_span < _STEPS_DITHERED * q_res:
        reason = (f"the probe's piezo excursion of {q_span * 1e9:.3g} nm is within {_STEPS_DITHERED} steps of the "
                  f"position reading's resolution ({q_res * 1e9:.3g} nm)")
    elif not ks > 0:
        reason = (f"the probe found no positive stiffness (k_s = {ks:.3g} N/m): the fibril is slack at the probe, "
                  "or the force changes are lost in the sensor noise")
    elif ks_sd > trust_rel_uncertainty * ks:
        if ks - 2.0 * ks_sd > 0 and math.isfinite(ks_sd):
            empty.update(upper_bound_n_per_m=ks + 2.0 * ks_sd)
        reason = (f"the series stiffness is uncertain by {100 * ks_sd / ks:.0f} % (more than "
                  f"{100 * trust_rel_uncertainty:.0f} %): the probe's force change of {peak * 1e9:.3g} nN is too "
                  "small against the force noise")
    elif ks >= kc_n_per_m:
        reason = (f"the series stiffness {ks:.4g} N/m is not below the cantilever's {kc_n_per_m:.4g} N/m: "
                  "check the calibrated K_c")
    empty.update(series_stiffness_n_per_m=ks, series_stiffness_sd_n_per_m=ks_sd)
    if ks > 0:
        inv_kf = 1.0 / ks - 1.0 / kc_n_per_m
        inv_sd = ks_sd / (ks * ks)
        if inv_kf > 2.0 * inv_sd and inv_kf > 0:
            kf = 1.0 / inv_kf
            empty.update(fibril_stiffness_n_per_m=kf, fibril_stiffness_sd_n_per_m=kf * kf * inv_sd)
            g = (kc_n_per_m + kf) / kc_n_per_m
            empty.update(fibril_damping_ns_per_m=ds * g * g, fibril_damping_sd_ns_per_m=ds_sd * g * g)
        elif inv_kf + 2.0 * inv_sd > 0:
            empty.update(fibril_stiffness_min_n_per_m=1.0 / (inv_kf + 2.0 * inv_sd))
    return Identification(trusted=not reason, reason=reason, **empty)  # type: ignore[arg-type]
