"""A rig on a PI digital piezo controller, spoken to in GCS 2 through PI's `pipython`.

Per tick the backend sends `MOV <axis> <target>` (no answer) and asks `POS? <axis>` and the
force input (`TSP? <ch>` by default). The controller keeps the only error it stores until
`ERR?` reads it, so `ERR?` is asked every `error_check_every` ticks and at every state change,
and a non-zero code becomes a `RigError` naming it. pipython's own check (one `ERR?` after every
command) would double the round trips, so it is on only while opening.

Force: the cantilever sensor's voltage goes to an analog input of the controller (on an E-709
the analog input line of its I/O socket, input signal channel 2; on an E-727 channels 4–7,
model dependent), read as `TSP?` with that channel's mechanics scaling set to read volts, or as
`TNS?` (−100..100 over the input range). The channel must not drive the axis target: `open()`
checks the controller's "ADC Channel for Target" parameter.
"""

from __future__ import annotations

import math
import time
from typing import Any

from ..calibration import Calibration
from ..link_timing import LinkStats, LinkTimer, require_fast_link
from ..rig import RigError, RigLimits
from ._connect import connect
from .settings import GcsSettings


def _gcs_errors() -> tuple[type[BaseException], ...]:
    from pipython import GCSError

    return (GCSError, OSError)


def _translate(code: int) -> str:
    from pipython import GCSError

    return str(GCSError.translate_error(code))


class GcsRig:
    """Piezo on a PI GCS controller in closed loop; force from a controller analog input."""

    backend = "gcs"
    virtual_time = False

    def __init__(self, settings: GcsSettings, calibration: Calibration) -> None:
        self.settings = settings
        self.calibration = calibration
        self.period_s = settings.period_s
        self.limits = RigLimits(
            x_min_m=calibration.travel_min_m, x_max_m=calibration.travel_max_m, force_max_n=settings.force_max_n
        )
        self.link = LinkTimer()
        self.link_check: LinkStats | None = None
        self.fault: str | None = None
        self.idn = ""
        self.controller_travel_m: tuple[float, float] | None = None
        self.analog_target = "not checked"
        self._dev: Any = None
        self._g: Any = None
        self._held = False
        self._servo_released = False
        self._target_m = math.nan
        self._read_s = 0.0
        self._ticks = 0

    # -- Rig contract ---------------------------------------------------------------------
    def open(self) -> None:
        """Connect, check axis/channel/limits, servo on, hold the present position, measure the link."""
        if self._dev is not None:
            return
        s = self.settings
        errors = _gcs_errors()
        try:
            self._dev = connect(s)
        except errors as exc:
            raise RigError(f"cannot reach the GCS controller at {s.address()}: {exc}") from exc
        try:
            self._setup()
        except errors as exc:
            self._drop()
            raise RigError(f"GCS controller at {s.address()} refused the setup: {exc}") from exc
        except RigError:
            self._drop()
            raise
        if s.check_link_on_open:
            try:
                self.check_link()
            except RigError:
                self.close()
                raise

    def _setup(self) -> None:
        s, dev = self.settings, self._dev
        dev.timeout = int(s.timeout_s * 1000)
        dev.errcheck = True
        g = dev.gcsdevice
        self._g = g
        self.idn = g.qIDN().strip()
        g.qERR()  # the controller keeps one error: clear what an earlier session left
        axes = g.qSAI()
        if s.axis not in axes:
            raise RigError(f"controller {self.idn!r} has no axis {s.axis!r} (it has {', '.join(axes)})")
        channels = int(g.qTSC())
        if s.force_channel > channels:
            raise RigError(f"force channel {s.force_channel} does not exist: controller {self.idn!r} has {channels} input channels")
        self._check_analog_target()
        unit = s.position_unit_m
        tmn = float(g.qTMN(s.axis)[s.axis]) * unit
        tmx = float(g.qTMX(s.axis)[s.axis]) * unit
        self.controller_travel_m = (tmn, tmx)
        cal = self.calibration
        lo, hi = max(tmn, cal.travel_min_m), min(tmx, cal.travel_max_m)
        if not lo < hi:
            raise RigError(
                f"calibrated travel {cal.travel_min_m * 1e6:.3f}..{cal.travel_max_m * 1e6:.3f} um lies outside the "
                f"controller's travel {tmn * 1e6:.3f}..{tmx * 1e6:.3f} um (TMN?/TMX?)"
            )
        self.limits = RigLimits(x_min_m=lo, x_max_m=hi, force_max_n=s.force_max_n)
        g.SVO(s.axis, True)
        if not g.qSVO(s.axis)[s.axis]:
            raise RigError(f"servo of axis {s.axis} did not switch on")
        x0 = float(g.qPOS(s.axis)[s.axis]) * unit
        self._target_m = min(max(x0, lo), hi)
        if self._target_m != x0:
            g.MOV(s.axis, self._target_m / unit)
        self._query_force = g.qTSP if s.force_query == "TSP?" else g.qTNS
        dev.errcheck = False  # from here ERR? is asked on our schedule (module docstring)
        self._held = False
        self._servo_released = False
        self.fault = None
        self._ticks = 0
        self.link.reset()

    def _check_analog_target(self) -> None:
        s, g = self.settings, self._g
        if s.analog_target_param is None:
            self.analog_target = "not checked"
            return
        param = f"0x{s.analog_target_param:08X}"
        try:
            answer = g.read(f"SPA? {s.axis} {param}")
            value = int(answer.split("=", 1)[1].strip(), 0)
        except _gcs_errors() + (ValueError, IndexError) as exc:
            self.analog_target = f"not readable ({exc})"
            self._flush()
            return
        if value == s.force_channel:
            raise RigError(
                f"input channel {s.force_channel} (the force sensor) drives axis {s.axis}'s target "
                f"(parameter {param} = {value}); set it to 0 before pulling"
            )
        self.analog_target = f"{param} = {value}"

    def _flush(self) -> None:
        """Drop a late answer and the error a failed query left."""
        try:
            self._g.dll.flush()
            self._g.qERR()
        except _gcs_errors() + (AttributeError,):
            pass

    def read(self) -> tuple[float, float]:
        """(force [N], piezo position [m]) from `POS?` and the force input channel."""
        g = self._g
        if g is None:
            raise RigError("GCS rig is not open")
        s = self.settings
        t0 = time.perf_counter()
        try:
            pos = g.qPOS(s.axis)[s.axis]
            raw = self._query_force(s.force_channel)[s.force_channel]
        except _gcs_errors() as exc:
            raise self._raise_fault(f"lost the GCS controller at {s.address()} while reading: {exc}") from exc
        self._read_s = time.perf_counter() - t0
        return self.calibration.force_n(raw / s.force_units_per_volt), pos * s.position_unit_m

    def command(self, x_p_m: float) -> None:
        """Move to x_p_m [m], clamped to the travel; NaN or a stopped rig keep the last target."""
        g = self._g
        if g is None:
            raise RigError("GCS rig is not open")
        if self._held:
            return
        if x_p_m == x_p_m:  # NaN never reaches the piezo
            lim = self.limits
            self._target_m = lim.x_min_m if x_p_m < lim.x_min_m else lim.x_max_m if x_p_m > lim.x_max_m else x_p_m
        s = self.settings
        t0 = time.perf_counter()
        try:
            g.MOV(s.axis, self._target_m / s.position_unit_m)
            self._ticks += 1
            code = int(g.qERR()) if self._ticks % s.error_check_every == 0 else 0
        except _gcs_errors() as exc:
            raise self._raise_fault(f"lost the GCS controller at {s.address()} while moving: {exc}") from exc
        self.link.add(self._read_s + time.perf_counter() - t0)
        self._read_s = 0.0
        if code:
            raise self._raise_fault(f"GCS controller reports error {code}: {_translate(code)}")

    def stop(self) -> None:
        """Send no new targets (the controller holds the last one in closed loop); then the servo as configured."""
        self._held = True
        g = self._g
        if g is None or self._servo_released or not self.settings.servo_off_on_stop:
            return
        axis = self.settings.axis
        try:
            g.SVO(axis, False)
            if g.qSVO(axis)[axis]:  # SVO has no answer: ask, which also waits for the controller
                self.fault = self.fault or f"servo of axis {axis} did not switch off in stop()"
            else:
                self._servo_released = True
        except _gcs_errors() as exc:  # stop() is the safety path: record, never raise
            self.fault = self.fault or f"servo off failed in stop(): {exc}"

    def rearm(self) -> None:
        """Accept commands again after `stop()` or a fault, once the controller reports no error."""
        g = self._g
        if g is None:
            raise RigError("GCS rig is not open")
        s = self.settings
        try:
            code = int(g.qERR())
            if code:
                raise RigError(f"GCS controller still reports error {code}: {_translate(code)}")
            if self._servo_released or not g.qSVO(s.axis)[s.axis]:
                g.SVO(s.axis, True)  # PI controllers set the target to the present position here
                self._servo_released = False
            self._target_m = float(g.qPOS(s.axis)[s.axis]) * s.position_unit_m
        except _gcs_errors() as exc:
            raise self._raise_fault(f"lost the GCS controller at {s.address()} while re-arming: {exc}") from exc
        self.fault = None
        self._held = False

    @property
    def held(self) -> bool:
        return self._held

    def close(self) -> None:
        """Stop, then disconnect; idempotent."""
        if self._dev is None:
            return
        self.stop()
        self._drop()

    def _drop(self) -> None:
        dev, self._dev, self._g = self._dev, None, None
        try:
            dev.__exit__(None, None, None)  # unregisters pipython's callback, closes the interface
        except Exception:  # noqa: BLE001 - a dead link must not stop the release
            pass

    def describe(self) -> dict[str, Any]:
        """Backend, controller, link, limits and calibration, for the run snapshot."""
        s = self.settings
        stats = self.link.stats()
        return {
            "backend": self.backend,
            "controller": self.idn,
            "address": s.address(),
            "settings": s.model_dump(mode="json"),
            "controller_travel_m": list(self.controller_travel_m) if self.controller_travel_m else None,
            "limits": self.limits.model_dump(mode="json"),
            "analog_target": self.analog_target,
            "link_check": self.link_check.model_dump() if self.link_check else None,
            "link": stats.model_dump() if stats else None,
            "fault": self.fault,
            "calibration": self.calibration.model_dump(mode="json"),
        }

    # -- link -----------------------------------------------------------------------------
    def check_link(self, period_s: float | None = None, ticks: int | None = None) -> LinkStats:
        """Time `ticks` hold ticks (read + MOV of the present target); RigError if too slow for period_s."""
        if self._g is None:
            raise RigError("GCS rig is not open")
        if self._held:
            raise RigError("GCS rig is stopped; re-arm it before checking the link")
        period = period_s or self.period_s
        timer = LinkTimer(ticks or self.settings.check_ticks)
        for _ in range(ticks or self.settings.check_ticks):
            t0 = time.perf_counter()
            self.read()
            self.command(self._target_m)
            timer.add(time.perf_counter() - t0)
        self._check_error()
        stats = timer.stats()
        assert stats is not None
        self.link_check = stats
        require_fast_link(stats, period, self.settings.link_budget, f"the GCS link ({self.settings.address()})")
        return stats

    def _check_error(self) -> None:
        try:
            code = int(self._g.qERR())
        except _gcs_errors() as exc:
            raise self._raise_fault(f"lost the GCS controller at {self.settings.address()}: {exc}") from exc
        if code:
            raise self._raise_fault(f"GCS controller reports error {code}: {_translate(code)}")

    def _raise_fault(self, message: str) -> RigError:
        self.fault = message
        self._held = True
        return RigError(message)
