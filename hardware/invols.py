"""A fresh deflection sensitivity (InvOLS) from a contact ramp against a rigid stop (pure, numpy).

With the lever pressed on a stop that does not give, every metre the closed-loop piezo moves past the contact
point is a metre of lever deflection, so in contact InvOLS = dx_p/dV. `fit_invols` finds the contact point,
fits a straight line to the contact part and refuses data it cannot trust, saying why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

MIN_POINTS = 10  # on each side of the contact point
MIN_R_SQUARED = 0.999  # of the straight line through the contact part
MAX_SLOPE_CHANGE = 0.05  # across the contact part (quadratic fit), when statistically significant
MIN_SLOPE_RATIO = 10.0  # contact slope over free slope
MIN_RISE_SIGMAS = 20.0  # signal change over the contact part, in residual standard deviations
SKIP_AFTER_CONTACT = 0.05  # of the contact span, left out of the fit next to the contact point


class InvolsFitError(ValueError):
    """A ramp that gives no trustworthy InvOLS; the message says why."""


@dataclass(frozen=True)
class InvolsFit:
    """The fitted InvOLS [m/V] with its standard uncertainty, and what the fit saw."""

    invols_m_per_v: float
    uncertainty_m_per_v: float
    contact_position_m: float  # piezo position of the contact point
    free_level_v: float  # sensor output of the free lever at the contact point
    r_squared: float  # of the straight line through the contact part
    slope_change: float  # relative change of dV/dx across the contact part (quadratic fit)
    contact_points: int  # points in the straight-line fit
    total_points: int

    @property
    def relative_uncertainty(self) -> float:
        return self.uncertainty_m_per_v / abs(self.invols_m_per_v)

    def describe(self) -> str:
        return (f"contact ramp against a rigid stop: {self.contact_points} of {self.total_points} points in contact "
                f"from x_p = {self.contact_position_m * 1e6:.4g} um, R^2 = {self.r_squared:.6f}")


def _hinge_fit(u: NDArray[np.float64], v: NDArray[np.float64], m: int) -> tuple[float, int, NDArray[np.float64]]:
    """Best continuous two-segment line v = a + b0·u + b1·max(0, u − u[k]) over k (u sorted ascending).

    Least squares for every breakpoint at once from running sums; returns (SSE, k, [a, b0, b1]).
    """
    n = u.size
    rev = slice(None, None, -1)
    tail = {name: np.cumsum(arr[rev])[rev] for name, arr in (("n", np.ones(n)), ("u", u), ("uu", u * u), ("v", v),
                                                                  ("uv", u * v))}
    ks = np.arange(m, n - m + 1)
    c = u[ks]
    nt, su, suu, sv, suv = (tail[k][ks] for k in ("n", "u", "uu", "v", "uv"))
    sh = su - nt * c
    shh = suu - 2 * c * su + nt * c * c
    suh = suu - c * su
    shv = suv - c * sv
    N, SU, SUU, SV, SUV, SVV = float(n), u.sum(), (u * u).sum(), v.sum(), (u * v).sum(), (v * v).sum()
    xtx = np.empty((ks.size, 3, 3))
    xtx[:, 0, 0], xtx[:, 0, 1], xtx[:, 0, 2] = N, SU, sh
    xtx[:, 1, 0], xtx[:, 1, 1], xtx[:, 1, 2] = SU, SUU, suh
    xtx[:, 2, 0], xtx[:, 2, 1], xtx[:, 2, 2] = sh, suh, shh
    xtv = np.stack([np.full(ks.size, SV), np.full(ks.size, SUV), shv], axis=1)
    ok = np.abs(np.linalg.det(xtx)) > 1e-12 * N**3
    sse = np.full(ks.size, np.inf)
    beta = np.zeros((ks.size, 3))
    if ok.any():
        beta[ok] = np.linalg.solve(xtx[ok], xtv[ok][..., None])[..., 0]
        sse[ok] = SVV - np.einsum("ij,ij->i", beta[ok], xtv[ok])
    best = int(np.argmin(sse))
    return float(sse[best]), int(ks[best]), beta[best]


def fit_invols(x_p_m: ArrayLike, volts: ArrayLike, *, min_points: int = MIN_POINTS,
               min_r_squared: float = MIN_R_SQUARED, max_slope_change: float = MAX_SLOPE_CHANGE) -> InvolsFit:
    """InvOLS = dx_p/dV [m/V] ± u from one pass of a contact ramp (piezo position x_p [m], sensor output [V]).

    The ramp may approach from either side (contact at the high or the low end of x_p) and need not be
    sorted; give one pass (approach or retract), not both. Steps: (1) the contact point is the breakpoint of
    the best continuous two-segment line (free part, contact part) by least squares; (2) the contact part,
    less the first `SKIP_AFTER_CONTACT` of its span, gets a straight line V = a + s·x_p (noise taken to be in
    V: the closed-loop piezo position is the reference); InvOLS = 1/s with u = se(s)/s², se(s) the
    slope's standard error from the residuals. Refused (`InvolsFitError`): fewer than `min_points` points on
    either side of the contact point; no clear contact (the slope grows less than `MIN_SLOPE_RATIO`×, or the
    contact part's rise is under `MIN_RISE_SIGMAS` residual standard deviations); a non-linear contact (R²
    below `min_r_squared`, or the slope changes by more than `max_slope_change` across the contact part,
    significantly at 3σ).
    """
    try:
        with np.errstate(all="ignore"):
            fit = _fit(np.asarray(x_p_m, dtype=float), np.asarray(volts, dtype=float), min_points, min_r_squared,
                       max_slope_change)
    except np.linalg.LinAlgError as exc:
        raise InvolsFitError(f"the ramp gives a degenerate fit ({exc}); check that x_p and the signal vary") from None
    numbers = (fit.invols_m_per_v, fit.uncertainty_m_per_v, fit.contact_position_m, fit.free_level_v, fit.r_squared,
               fit.slope_change)
    if not all(np.isfinite(numbers)):
        raise InvolsFitError("the ramp gives no finite InvOLS; check the units (metres and volts)")
    return fit


def _fit(x: NDArray[np.float64], v: NDArray[np.float64], min_points: int, min_r_squared: float,
         max_slope_change: float) -> InvolsFit:
    if x.ndim != 1 or v.ndim != 1 or x.size != v.size:
        raise InvolsFitError(f"x_p_m and volts must be two 1-D arrays of one length (got {x.shape} and {v.shape})")
    if not (np.isfinite(x).all() and np.isfinite(v).all()):
        raise InvolsFitError("the ramp contains NaN or infinite values")
    n = x.size
    if n < 2 * min_points:
        raise InvolsFitError(f"too few points: {n}; a ramp needs at least {2 * min_points} ({min_points} on each side "
                             "of the contact point)")
    order = np.argsort(x, kind="stable")
    x, v = x[order], v[order]
    if not x[-1] > x[0] or not np.ptp(v) > 0:
        raise InvolsFitError("no clear contact: the piezo position or the signal does not change over the ramp")
    # Work in standardised units (metres and volts differ by ~10⁷). A continuous two-segment line is the same
    # model whichever end the contact is at: the steeper segment is the contact part.
    xm, xs = x.mean(), x.std()
    vm, vs = v.mean(), v.std()
    u, vn = (x - xm) / xs, (v - vm) / vs
    _, k, beta = _hinge_fit(u, vn, min_points)
    left, right = float(beta[1]), float(beta[1] + beta[2])
    contact_idx = np.arange(k, n) if abs(right) >= abs(left) else np.arange(k, -1, -1)
    free_slope, contact_slope = (left, right) if abs(right) >= abs(left) else (right, left)
    contact_x = float(x[k])
    free_level = float(vm + vs * (beta[0] + left * u[k]))
    ratio = abs(contact_slope) / max(abs(free_slope), 1e-300)
    if ratio < MIN_SLOPE_RATIO:
        raise InvolsFitError(f"no clear contact: the slope after the best contact point (x_p = {contact_x * 1e6:.4g} um) is "
                             f"only {ratio:.3g}x the slope before it (needs {MIN_SLOPE_RATIO:g}x); the ramp may start in "
                             "contact or never touch the stop")
    span = abs(float(x[contact_idx[-1]]) - contact_x)
    keep = np.abs(x[contact_idx] - contact_x) >= SKIP_AFTER_CONTACT * span
    sel = contact_idx[keep]
    m = sel.size
    if m < min_points:
        raise InvolsFitError(f"too few points after the contact point: {m} (needs {min_points})")
    xc, vc = x[sel], v[sel]
    xc0 = xc - xc.mean()
    sxx = float(np.dot(xc0, xc0))
    s = float(np.dot(xc0, vc - vc.mean()) / sxx) if sxx > 0 else 0.0
    if not s:
        raise InvolsFitError("no clear contact: the signal does not change over the contact part")
    resid = vc - vc.mean() - s * xc0
    sse_c = float(np.dot(resid, resid))
    sst = float(np.dot(vc - vc.mean(), vc - vc.mean()))
    sigma = (sse_c / (m - 2)) ** 0.5
    rise = abs(s) * float(np.ptp(xc))
    if rise < MIN_RISE_SIGMAS * sigma:
        raise InvolsFitError(f"no clear contact: the signal changes by {rise:.3g} V over the contact part, under "
                             f"{MIN_RISE_SIGMAS:g}x its scatter ({sigma:.3g} V)")
    r2 = 1.0 - sse_c / sst
    if r2 < min_r_squared:
        raise InvolsFitError(f"non-linear contact: R^2 = {r2:.5f} of the straight line through the contact part is "
                             f"below {min_r_squared:g} (stop not rigid, sensor out of its linear range, or slipping)")
    # Curvature: V = a + s'·(x − x̄) + c2·((x − x̄)² − mean); the slope changes by 2·c2·span across the part.
    q = xc0 * xc0 - float(np.mean(xc0 * xc0))
    design = np.stack([np.ones(m), xc0, q], axis=1)
    coef, *_ = np.linalg.lstsq(design, vc, rcond=None)
    r_q = vc - design @ coef
    cov = float(np.dot(r_q, r_q)) / (m - 3) * np.linalg.inv(design.T @ design)
    c2, se_c2 = float(coef[2]), float(cov[2, 2]) ** 0.5
    change = abs(2.0 * c2 * float(np.ptp(xc)) / float(coef[1]))
    if change > max_slope_change and abs(c2) > 3.0 * se_c2:
        raise InvolsFitError(f"non-linear contact: the slope changes by {100 * change:.3g} % across the contact part "
                             f"(limit {100 * max_slope_change:g} %)")
    se_s = sigma / sxx**0.5
    return InvolsFit(invols_m_per_v=1.0 / s, uncertainty_m_per_v=se_s / (s * s), contact_position_m=contact_x,
                     free_level_v=free_level, r_squared=r2, slope_change=change, contact_points=m, total_points=n)
