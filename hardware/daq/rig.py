"""A rig on a DAQ card: piezo amplifier commanded by an analog output, monitor and force read as volts.

Volts become SI here, through the rig's `Calibration`: position x = s_m·(V − V0_m) from the
monitor, force f = s_f·(V − V0_f), amplifier input V = x/s_c + V0_c. Commands are clamped to the
calibrated travel and to the analog output range, whichever is narrower.
"""

from __future__ import annotations

import math
import time
from typing import Any

from ..calibration import Calibration, CalibrationError
from ..link_timing import LinkStats, LinkTimer, require_fast_link
from ..rig import RigError, RigLimits
from .clock import EdgeTracker
from .io import DaqIO, NidaqmxIO
from .settings import DaqSettings


def _limits(settings: DaqSettings, cal: Calibration) -> RigLimits:
    """Calibrated travel ∩ positions the AO range can command."""
    a = cal.command_position_m(settings.ao_min_v)
    b = cal.command_position_m(settings.ao_max_v)
    lo, hi = max(min(a, b), cal.travel_min_m), min(max(a, b), cal.travel_max_m)
    if not lo < hi:
        raise RigError(
            f"the AO range {settings.ao_min_v:g}..{settings.ao_max_v:g} V commands {min(a, b) * 1e6:.3f}.."
            f"{max(a, b) * 1e6:.3f} um, outside the calibrated travel "
            f"{cal.travel_min_m * 1e6:.3f}..{cal.travel_max_m * 1e6:.3f} um"
        )
    return RigLimits(x_min_m=lo, x_max_m=hi, force_max_n=settings.force_max_n)


class DaqRig:
    """Piezo amplifier on an analog output; position monitor and force sensor on analog inputs."""

    backend = "daq"
    virtual_time = False

    def __init__(self, settings: DaqSettings, calibration: Calibration, io: DaqIO | None = None) -> None:
        self.settings = settings
        self.calibration = calibration
        self.period_s = settings.period_s
        self.limits = RigLimits(
            x_min_m=calibration.travel_min_m, x_max_m=calibration.travel_max_m, force_max_n=settings.force_max_n
        )
        self.io: DaqIO = io if io is not None else NidaqmxIO()
        self.paced_by_hardware = False
        """True when `read()` waits for the DAQ sample clock, which then paces the loop (`ClockPaced`)."""
        self.late_s = 0.0
        """Lateness of the last read after its sample clock edge, on the host's estimate of the DAQ clock [s]."""
        self.late_ticks = 0
        """Reads the DAQ reported late or that missed sample clocks."""
        self.missed_samples = 0
        """Sample clocks that passed with no read of their own."""
        self.late_writes = 0
        """Writes the DAQ reported as not done before the next sample clock."""
        self.ticks = 0
        self._edges = EdgeTracker(settings.period_s)
        self.fault: str | None = None
        self.link_check: LinkStats | None = None
        self._open = False
        self._held = False
        self._target_m = math.nan
        self._target_v = math.nan

    # -- Rig contract ---------------------------------------------------------------------
    def open(self) -> None:
        """Create the channels, hold the position the monitor reads, start the sample clock."""
        if self._open:
            return
        cal = self.calibration
        try:
            cal.command_volts(0.0)
            cal.monitor_position_m(0.0)
        except CalibrationError as exc:
            raise RigError(f"a DAQ rig needs piezo command and monitor scales: {exc}") from exc
        self.limits = _limits(self.settings, cal)
        self._start_io()
        self._held = False
        self.fault = None
        self.late_ticks = 0
        self.missed_samples = 0
        self.late_writes = 0
        self.ticks = 0

    def _start_io(self) -> None:
        """Open the tasks, hold the position the monitor reads, start the timing."""
        monitor_v, _ = self.io.open(self.settings)
        try:
            self._set_target(self.calibration.monitor_position_m(monitor_v))
            self.paced_by_hardware = self.io.start(self._target_v)
        except RigError:
            self.io.close()
            raise
        self._edges.reset()
        self.late_s = 0.0
        self._open = True

    def recover(self) -> None:
        """After a driver error: release the tasks and start them again, holding where the monitor reads
        (`Recovering`); RigError if the device still refuses. Commands stay held until `rearm()`."""
        self._open = False
        self.io.close()
        self._held = True
        self._start_io()

    def _set_target(self, x_p_m: float) -> None:
        lim = self.limits
        x = lim.x_min_m if x_p_m < lim.x_min_m else lim.x_max_m if x_p_m > lim.x_max_m else x_p_m
        v = self.calibration.command_volts(x)
        s = self.settings
        self._target_v = s.ao_min_v if v < s.ao_min_v else s.ao_max_v if v > s.ao_max_v else v
        self._target_m = x

    def read(self) -> tuple[float, float]:
        """(force [N], piezo position [m]); waits for the sample clock when hardware timed."""
        if not self._open:
            raise RigError("DAQ rig is not open")
        try:
            monitor_v, force_v, missed, t_ns = self.io.read()
        except RigError as exc:
            self.fault, self._held = str(exc), True
            raise
        if missed:
            self.late_ticks += 1
            self.missed_samples += missed
        if self.paced_by_hardware:
            self.late_s = self._edges.update(t_ns, 1 + missed)
        cal = self.calibration
        return cal.force_n(force_v), cal.monitor_position_m(monitor_v)

    def command(self, x_p_m: float) -> None:
        """Output the amplifier voltage for x_p_m [m], clamped; NaN or a stopped rig output the last target."""
        if not self._open:
            raise RigError("DAQ rig is not open")
        if not self._held and x_p_m == x_p_m:  # NaN never reaches the piezo
            self._set_target(x_p_m)
        try:
            # Written every tick, held or not: a hardware-timed output wants one sample per clock.
            if not self.io.write(self._target_v):
                self.late_writes += 1
        except RigError as exc:
            self.fault, self._held = str(exc), True
            raise
        self.ticks += 1

    def stop(self) -> None:
        """Hold the last target from now on (the output keeps being written at it); idempotent."""
        self._held = True

    def rearm(self) -> None:
        """Accept commands again after `stop()` or a fault."""
        if not self._open:
            raise RigError("DAQ rig is not open")
        self.fault = None
        self._held = False

    def clock_counts(self) -> dict[str, int]:
        """Late reads, sample clocks missed and late writes since open (`ClockPaced`)."""
        return {"late_ticks": self.late_ticks, "missed_samples": self.missed_samples, "late_writes": self.late_writes}

    @property
    def held(self) -> bool:
        return self._held

    def close(self) -> None:
        """Stop and release the tasks; idempotent."""
        self._held = True
        if not self._open:
            return
        self._open = False
        self.io.close()

    def describe(self) -> dict[str, Any]:
        """Backend, device, timing, late ticks, limits and calibration, for the run snapshot."""
        return {
            "backend": self.backend,
            "settings": self.settings.model_dump(mode="json"),
            "io": self.io.info(),
            "paced_by_hardware": self.paced_by_hardware,
            "late_ticks": self.late_ticks,
            "missed_samples": self.missed_samples,
            "late_writes": self.late_writes,
            "clock_period_s": self._edges.period_ns * 1e-9 if self.paced_by_hardware else None,
            "ticks": self.ticks,
            "limits": self.limits.model_dump(mode="json"),
            "link_check": self.link_check.model_dump() if self.link_check else None,
            "fault": self.fault,
            "calibration": self.calibration.model_dump(mode="json"),
        }

    def check_link(self, period_s: float | None = None, ticks: int | None = None) -> LinkStats:
        """Run `ticks` hold ticks; RigError on late sample clocks (hardware timed) or slow on-demand I/O."""
        if not self._open:
            raise RigError("DAQ rig is not open")
        n = ticks or self.settings.check_ticks
        period = period_s or self.period_s
        timer = LinkTimer(n)
        late0 = self.late_ticks
        for _ in range(n):
            t0 = time.perf_counter()
            self.read()
            self.command(self._target_m)
            timer.add(time.perf_counter() - t0)
        stats = timer.stats()
        assert stats is not None
        self.link_check = stats
        late = self.late_ticks - late0
        if self.paced_by_hardware:
            if late:
                raise RigError(
                    f"the DAQ missed {late} of {n} sample clocks at {1.0 / period:.0f} Hz "
                    f"(one tick takes {stats.text()}, waiting for the clock included)"
                )
        else:
            require_fast_link(stats, period, self.settings.link_budget, f"on-demand I/O on {self.settings.device}")
        return stats
