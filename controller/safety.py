"""Per-tick safety checks: limits, sensor sanity and rupture detection (pure, no I/O).

Both checkers return small integer codes so the loop allocates nothing on the happy path;
`REASONS` turns a code into the message a run ends with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

OK = 0
FORCE_LIMIT = 1
STRAIN_LIMIT = 2
TRAVEL_LIMIT = 3
SENSOR_NAN = 4
SENSOR_RANGE = 5
SENSOR_STUCK = 6
POSITION_RANGE = 7
RUPTURE = 8
UNTRUSTED = 9

REASONS = {
    FORCE_LIMIT: "force limit exceeded",
    STRAIN_LIMIT: "strain limit exceeded",
    TRAVEL_LIMIT: "piezo command reached the end of its travel",
    SENSOR_NAN: "sensor reading is not a number",
    SENSOR_RANGE: "force reading outside the sensor's range",
    SENSOR_STUCK: "sensor readings stuck at one value",
    POSITION_RANGE: "piezo position reading outside its travel",
    RUPTURE: "rupture: sudden force drop",
    UNTRUSTED: "the identification at the preload is not trusted",
}


@dataclass(frozen=True)
class SafetyLimits:
    """Limits checked every tick (SI). A protocol may tighten force and strain."""

    force_max_n: float
    x_min_m: float
    x_max_m: float
    strain_max: float = math.inf
    sensor_range_n: float = math.inf
    slew_max_m_per_s: float = 2e-3
    stuck_ticks: int = 500
    position_margin_m: float = 1e-6


class LimitMonitor:
    """Checks each reading and command against `SafetyLimits`."""

    __slots__ = ("lim", "_last_f", "_last_x", "_same", "_slew")

    def __init__(self, limits: SafetyLimits, period_s: float) -> None:
        self.lim = limits
        self._slew = limits.slew_max_m_per_s * period_s
        self.reset()

    def reset(self) -> None:
        self._last_f = math.nan
        self._last_x = math.nan
        self._same = 0

    def check_reading(self, f: float, x: float, strain: float) -> int:
        """Code of the first limit the reading breaks (OK = 0)."""
        lim = self.lim
        if f != f or x != x:
            return SENSOR_NAN
        if abs(f) > lim.sensor_range_n:
            return SENSOR_RANGE
        if x < lim.x_min_m - lim.position_margin_m or x > lim.x_max_m + lim.position_margin_m:
            return POSITION_RANGE
        if f == self._last_f and x == self._last_x:
            self._same += 1
            if lim.stuck_ticks and self._same >= lim.stuck_ticks:
                return SENSOR_STUCK
        else:
            self._same = 0
            self._last_f = f
            self._last_x = x
        if abs(f) > lim.force_max_n:
            return FORCE_LIMIT
        if strain > lim.strain_max:
            return STRAIN_LIMIT
        return OK

    def limit_command(self, u: float, last_u: float) -> float:
        """The command with its step limited to the slew rate."""
        s = self._slew
        if u > last_u + s:
            return last_u + s
        if u < last_u - s:
            return last_u - s
        return u

    def check_command(self, u: float) -> int:
        """TRAVEL_LIMIT when the command sits at an end of the travel."""
        lim = self.lim
        if u >= lim.x_max_m or u <= lim.x_min_m:
            return TRAVEL_LIMIT
        return OK


class RuptureDetector:
    """Flags a sudden force drop that the command does not ask for.

    Rupture when, within the last `window` ticks, the force fell from its peak by more than
    max(`drop_fraction`·peak, `min_drop_n`) while the command fell by less than half of that
    (so unloading on purpose is not a rupture), and the force is now below min(peak, command)
    by more than the same fraction (a force falling *toward* a lower command, as when a test
    starts above its preload, is the loop at work, not a break). Where the MEC runs, its residual
    f_cmp = f_hat − f (the model's expected force minus the measured one) must have jumped by
    at least half the drop as well: the piezo did not move, the force vanished.

    The detector is armed only once the force has reached the command and held it: no more than
    max(`arm_band_fraction`·|command|, `arm_band_n`) above it for `arm_ticks` ticks in a row (at
    the first setpoint, the preload). Before that a falling force is the loop bringing a fibril
    left loaded by an earlier run down to the preload, however fast it falls or undershoots, not a
    break. A force below the command counts as reached (a slack fibril loaded from zero arms the
    detector after `arm_ticks`, however slowly a controller brings it up to the preload, so a
    fibril that breaks on the way is still caught). Since `arm_ticks` ≥ `window`, the window
    holds only such ticks when it arms.
    """

    __slots__ = ("window", "drop_fraction", "min_drop_n", "min_peak_n", "arm_ticks", "arm_band_fraction",
                 "arm_band_n", "_f", "_r", "_c", "_i", "_n", "_settled", "armed")

    def __init__(self, window: int = 5, drop_fraction: float = 0.5, min_drop_n: float = 50e-9,
                 min_peak_n: float = 100e-9, arm_ticks: int = 20, arm_band_fraction: float = 0.1,
                 arm_band_n: float = 20e-9) -> None:
        self.window = window
        self.drop_fraction = drop_fraction
        self.min_drop_n = min_drop_n
        self.min_peak_n = min_peak_n
        self.arm_ticks = max(arm_ticks, window)
        self.arm_band_fraction = arm_band_fraction
        self.arm_band_n = arm_band_n
        self.reset()

    def reset(self) -> None:
        self._f = [0.0] * self.window
        self._r = [0.0] * self.window
        self._c = [0.0] * self.window
        self._i = 0
        self._n = 0
        self._settled = 0
        self.armed = False
        """the force has reached and held the command: drops count as ruptures from now on."""

    def update(self, f: float, f_cmd: float, residual: float | None) -> bool:
        """Feed this tick's force, command and MEC residual (None without MEC); True on rupture."""
        fs, rs, cs = self._f, self._r, self._c
        ruptured = False
        if not self.armed:
            band = self.arm_band_fraction * abs(f_cmd)
            self._settled = self._settled + 1 if f - f_cmd <= (band if band > self.arm_band_n else self.arm_band_n) else 0
            self.armed = self._settled >= self.arm_ticks
        elif self._n >= self.window:
            peak = max(fs)
            j = fs.index(peak)
            drop = peak - f
            if peak > self.min_peak_n and drop > self.min_drop_n and drop > self.drop_fraction * peak:
                held = min(peak, f_cmd)  # what the fibril carried that the command still asks for
                if cs[j] - f_cmd < 0.5 * drop and held - f > max(self.drop_fraction * held, self.min_drop_n):
                    ruptured = residual is None or residual - rs[j] > 0.5 * drop
        i = self._i
        fs[i] = f
        rs[i] = 0.0 if residual is None else residual
        cs[i] = f_cmd
        self._i = (i + 1) % self.window
        self._n += 1
        return ruptured
