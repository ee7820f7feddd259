"""Discrete linear filters for the control law, discretised once from continuous transfer functions.

Every continuous filter of the law (the feed-forward inverse model of eq. 5–7 and the force
estimator of eq. 9) is biproper and of order two. It is converted once, at construction, to a
zero-order-hold (ZOH) state-space realisation; each tick then costs a handful of float
operations. ZOH keeps the DC gain exactly and maps every continuous pole p to exp(p·Ts), which
matters here: the nominal fibril's fast pole sits near −5000 rad/s, where Tustin would fold it
to a ringing pole near z = −0.43 at 1 kHz.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm


@dataclass(frozen=True)
class DiscreteSS:
    """A discrete state-space realisation x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]."""

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]
    d: float
    period_s: float

    @property
    def poles(self) -> NDArray[np.complex128]:
        """Eigenvalues of A (the z-plane poles)."""
        return np.linalg.eigvals(self.a).astype(np.complex128)

    @property
    def dc_gain(self) -> float:
        """Steady-state gain C (I − A)⁻¹ B + D."""
        n = self.a.shape[0]
        if n == 0:
            return self.d
        return float(self.c @ np.linalg.solve(np.eye(n) - self.a, self.b) + self.d)


def tf2ss(num: Sequence[float] | NDArray[np.float64], den: Sequence[float] | NDArray[np.float64]
          ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Controllable canonical realisation (A, B, C, D) of the proper num(s)/den(s), highest power first.

    With den normalised to a monic d(s) = sⁿ + a₁sⁿ⁻¹ + … + aₙ and num padded to n + 1 coefficients
    (b₀ … bₙ): A has first row −a₁ … −aₙ over a shifted identity, B = e₁, D = b₀ and C = (bᵢ − b₀aᵢ).
    """
    den_a = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=np.float64)), "f")
    if den_a.size == 0:
        raise ValueError("the denominator is zero")
    num_a = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=np.float64)), "f")
    if num_a.size == 0:
        num_a = np.zeros(1)
    if num_a.size > den_a.size:
        raise ValueError("the transfer function is improper (numerator of higher order than the denominator)")
    num_a, den_a = num_a / den_a[0], den_a / den_a[0]
    n = den_a.size - 1
    num_a = np.concatenate([np.zeros(den_a.size - num_a.size), num_a])
    d = np.array([[num_a[0]]])
    if n == 0:  # a static gain: one state that nothing drives or reads (as scipy.signal.tf2ss gives it)
        return np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), d
    a = np.zeros((n, n))
    a[0, :] = -den_a[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros((n, 1))
    b[0, 0] = 1.0
    c = (num_a[1:] - num_a[0] * den_a[1:]).reshape(1, n)
    return a, b, c, d


def zoh(num: Sequence[float], den: Sequence[float], period_s: float) -> DiscreteSS:
    """ZOH-discretise the proper transfer function num(s)/den(s) (highest power first).

    The input is held over each period: exp(T·[[A, B], [0, 0]]) = [[A_d, B_d], [0, I]]; C and D stay.
    """
    if period_s <= 0:
        raise ValueError("period_s must be positive")
    a, b, c, d = tf2ss(num, den)
    n = a.shape[0]
    if n == 0:
        return DiscreteSS(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(np.squeeze(d)), period_s)
    block = np.zeros((n + 1, n + 1))
    block[:n, :n] = a
    block[:n, n:] = b
    held = expm(period_s * block)
    return DiscreteSS(np.asarray(held[:n, :n], float), np.asarray(held[:n, n], float).ravel(),
                      np.asarray(c, float).ravel(), float(np.squeeze(d)), period_s)


def inverse(ss: DiscreteSS) -> DiscreteSS:
    """The exact inverse system of a biproper realisation (D ≠ 0): output and input swap roles.

    x[k+1] = (A − B C / D) x[k] + (B / D) y[k],  u[k] = −(C / D) x[k] + y[k] / D.
    """
    if ss.d == 0.0:
        raise ValueError("only a biproper system (D ≠ 0) has a proper inverse")
    di = 1.0 / ss.d
    return DiscreteSS(ss.a - np.outer(ss.b, ss.c) * di, ss.b * di, -ss.c * di, di, ss.period_s)


class Filter2:
    """Runs a discrete realisation of order ≤ 2 on plain floats, keeping its state between ticks.

    Plain float arithmetic rather than numpy: at two states a numpy matrix product costs more
    in call overhead than the whole update.
    """

    __slots__ = ("_a11", "_a12", "_a21", "_a22", "_b1", "_b2", "_c1", "_c2", "_d", "_x1", "_x2", "ss")

    def __init__(self, ss: DiscreteSS) -> None:
        n = ss.a.shape[0]
        if n > 2:
            raise ValueError(f"Filter2 runs order ≤ 2, got {n}")
        a = np.zeros((2, 2))
        b = np.zeros(2)
        c = np.zeros(2)
        a[:n, :n] = ss.a
        b[:n] = ss.b
        c[:n] = ss.c
        self.ss = ss
        self._a11, self._a12, self._a21, self._a22 = (float(v) for v in a.ravel())
        self._b1, self._b2 = float(b[0]), float(b[1])
        self._c1, self._c2 = float(c[0]), float(c[1])
        self._d = float(ss.d)
        self._x1 = 0.0
        self._x2 = 0.0

    @property
    def coefficients(self) -> tuple[float, float, float, float, float, float, float, float, float]:
        """(a11, a12, a21, a22, b1, b2, c1, c2, d) exactly as `step` uses them (order < 2 padded with zeros)."""
        return (self._a11, self._a12, self._a21, self._a22, self._b1, self._b2, self._c1, self._c2, self._d)

    def reset(self, u0: float = 0.0) -> None:
        """Put the filter in the steady state for a constant input u0."""
        if u0 == 0.0 or self.ss.a.shape[0] == 0:
            self._x1 = self._x2 = 0.0
            return
        n = self.ss.a.shape[0]
        x = np.linalg.solve(np.eye(n) - self.ss.a, self.ss.b * u0)
        self._x1 = float(x[0])
        self._x2 = float(x[1]) if n > 1 else 0.0

    def step(self, u: float) -> float:
        """Output for input u at this tick, then advance the state one period."""
        x1 = self._x1
        x2 = self._x2
        y = self._c1 * x1 + self._c2 * x2 + self._d * u
        self._x1 = self._a11 * x1 + self._a12 * x2 + self._b1 * u
        self._x2 = self._a21 * x1 + self._a22 * x2 + self._b2 * u
        return y
