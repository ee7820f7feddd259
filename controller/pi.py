"""Discrete PI feedback C_FB = K_p + K_i/s (eq. 10) with anti-windup at the actuator range."""

from __future__ import annotations


class PI:
    """Backward-Euler PI: u[k] = K_p e[k] + I[k], I[k] = I[k−1] + K_i T_s e[k].

    Anti-windup by conditional integration: when the output would leave the range the caller
    allows (`lo`, `hi`: the room left in the piezo travel after the other command paths), the
    output is clamped and the integrator keeps its old value if the error pushes further out.
    """

    __slots__ = ("kp", "ki_ts", "integral")

    def __init__(self, kp: float, ki: float, period_s: float) -> None:
        self.kp = kp
        self.ki_ts = ki * period_s
        self.integral = 0.0

    def reset(self, integral: float = 0.0) -> None:
        """Clear (or preset) the integrator."""
        self.integral = integral

    def step(self, error: float, lo: float, hi: float) -> float:
        """Output for this tick's error, clamped to [lo, hi]."""
        candidate = self.integral + self.ki_ts * error
        u = self.kp * error + candidate
        if u > hi:
            if error <= 0.0:
                self.integral = candidate
            return hi
        if u < lo:
            if error >= 0.0:
                self.integral = candidate
            return lo
        self.integral = candidate
        return u
