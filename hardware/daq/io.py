"""The thin seam around NI-DAQmx: volts in, volts out, sample clock. Everything SI lives in `DaqRig`.

`NidaqmxIO` is the only code that calls `nidaqmx`, through its public API only (the version the
`daq` extra pins is the one the fake in the tests copies, call for call). In hardware-timed single
point (HWTSP) the AI task runs on its own sample clock at 1/period and the AO task is clocked by
`/<dev>/ai/SampleClock`, so the output written in one tick goes out on the next clock edge, one
period after the inputs were sampled (a zero-order hold, as the twin). In HWTSP a read of one
sample waits for the next sample clock: that wait paces the control loop, and nothing else does.

Lateness comes from the device: a read or write that missed its clock edge fails with NI-DAQmx's
late codes (-209800 read, -209801 write, -209802/-209803 missed clocks), which are counted, not
raised, and the task goes on; `total_samp_per_chan_acquired` after each read tells how many
sample clocks passed since the previous one, so a missed sample is counted even when no code says so.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ..rig import RigError
from .settings import DaqSettings

LATE_READ_CODES = frozenset({-209800, 209800, -209802, 209802, -209803})
"""Read late or sample clocks missed: NI-DAQmx error and warning codes."""
LATE_WRITE_CODES = frozenset({-209801, 209801})
"""Write did not complete before the next sample clock."""


class DaqIO(Protocol):
    """Voltage I/O of a DAQ rig: two analog inputs, one analog output, optional sample clock."""

    def open(self, settings: DaqSettings) -> tuple[float, float]:
        """Create the channels; one on-demand sample (position monitor [V], force sensor [V])."""

    def start(self, ao_v: float) -> bool:
        """Output ao_v [V], then start the timing the settings ask for; True when hardware timed."""

    def read(self) -> tuple[float, float, int, int]:
        """(position monitor [V], force sensor [V], sample clocks missed before this sample, host time it
        returned [monotonic ns]); waits for the next sample clock when hardware timed."""

    def write(self, ao_v: float) -> bool:
        """Output ao_v [V] (at the next sample clock when hardware timed); False if the device says it was late."""

    def close(self) -> None:
        """Stop and release the tasks; the output keeps its last value where the device allows; idempotent."""

    def info(self) -> dict[str, Any]:
        """Driver, device and timing facts for the run snapshot."""


class NidaqmxIO:
    """`DaqIO` on NI's `nidaqmx` package (needs the NI-DAQmx driver at run time)."""

    def __init__(self, clock: Callable[[], int] = time.monotonic_ns) -> None:
        """`clock`: the host clock [ns] a read's return is timed on (a test may give a simulated one)."""
        self._clock = clock
        self._ai: Any = None
        self._ao: Any = None
        self._buf = np.zeros(2)
        self.hardware_timed = False
        self.fallback: str | None = None
        self._acquired = 0
        self._info: dict[str, Any] = {}

    def open(self, settings: DaqSettings) -> tuple[float, float]:
        try:
            import nidaqmx
            from nidaqmx.constants import AOIdleOutputBehavior, TerminalConfiguration
            from nidaqmx.errors import DaqError
            from nidaqmx.stream_readers import AnalogMultiChannelReader
            from nidaqmx.stream_writers import AnalogSingleChannelWriter
        except ImportError as exc:
            raise RigError(f"the DAQ backend needs the nidaqmx package (pip install '.[daq]'): {exc}") from exc
        self._s = s = settings
        self._daq_error: type[Exception] = DaqError
        self.hardware_timed = False
        self.fallback = None
        self._acquired = 0
        terminal = {
            "differential": TerminalConfiguration.DIFF,
            "rse": TerminalConfiguration.RSE,
            "nrse": TerminalConfiguration.NRSE,
            "pseudo_differential": TerminalConfiguration.PSEUDO_DIFF,
            "default": TerminalConfiguration.DEFAULT,
        }[s.ai_terminal]
        try:
            system = nidaqmx.system.System.local()
            v = system.driver_version
            dev = system.devices[s.device]
            self._info = {
                "driver": f"NI-DAQmx {v.major_version}.{v.minor_version}.{v.update_version}",
                "device": s.device,
                "product": dev.product_type,
                "serial": int(dev.serial_num),
            }
            self._ai = nidaqmx.Task()
            for name in (s.ai_position_channel, s.ai_force_channel):
                self._ai.ai_channels.add_ai_voltage_chan(
                    s.channel(name), terminal_config=terminal, min_val=s.ai_min_v, max_val=s.ai_max_v
                )
            self._ao = nidaqmx.Task()
            ao = self._ao.ao_channels.add_ao_voltage_chan(s.channel(s.ao_command_channel), min_val=s.ao_min_v, max_val=s.ao_max_v)
            try:
                ao.ao_idle_output_behavior = AOIdleOutputBehavior.MAINTAIN_EXISTING_VALUE
                self._info["ao_idle"] = "maintain existing value"
            except DaqError as exc:
                self._info["ao_idle"] = f"device default ({exc.error_code})"
            self._reader = AnalogMultiChannelReader(self._ai.in_stream)
            self._writer = AnalogSingleChannelWriter(self._ao.out_stream, auto_start=False)
            self._reader.read_one_sample(self._buf, timeout=s.timeout_s)
        except DaqError as exc:
            self.close()
            raise RigError(f"NI-DAQmx refused {s.device}: {exc}") from exc
        except Exception as exc:  # DaqNotFoundError and friends when the driver is missing
            self.close()
            raise RigError(f"NI-DAQmx is not usable here: {exc}") from exc
        return float(self._buf[0]), float(self._buf[1])

    def start(self, ao_v: float) -> bool:
        from nidaqmx.constants import AcquisitionType, SampleTimingType

        s, DaqError = self._s, self._daq_error
        try:
            self._ao.start()
            self._writer.write_one_sample(ao_v, timeout=s.timeout_s)
            self._ao.stop()
            if s.timing != "on_demand":
                try:
                    self._hardware_timing(ao_v, AcquisitionType.HW_TIMED_SINGLE_POINT)
                    self.hardware_timed = True
                except DaqError as exc:
                    if s.timing == "hw_single_point":
                        raise
                    self.fallback = f"hardware-timed single point refused ({getattr(exc, 'error_code', '?')}): on-demand timing"
                    for task in (self._ai, self._ao):
                        task.stop()
                        task.timing.samp_timing_type = SampleTimingType.ON_DEMAND
            if not self.hardware_timed:
                self._ao.start()
                self._ai.start()
        except DaqError as exc:
            raise RigError(f"NI-DAQmx could not start {s.device}: {exc}") from exc
        self._info["timing"] = "hw_single_point" if self.hardware_timed else "on_demand"
        self._info["fallback"] = self.fallback
        return self.hardware_timed

    def _hardware_timing(self, ao_v: float, mode: Any) -> None:
        """AI on its own sample clock, AO on the AI's; the first output sample written before either starts.
        The AO starts first so that it is armed for the AI clock's first edge."""
        s = self._s
        rate = 1.0 / s.period_s
        self._ai.timing.cfg_samp_clk_timing(rate, sample_mode=mode)
        self._ao.timing.cfg_samp_clk_timing(rate, source=f"/{s.device}/ai/SampleClock", sample_mode=mode)
        self._writer.write_one_sample(ao_v, timeout=s.timeout_s)  # out at the first edge
        self._ao.start()
        self._ai.start()
        self._acquired = 0

    def read(self) -> tuple[float, float, int, int]:
        late = False
        try:
            self._reader.read_one_sample(self._buf, timeout=self._s.timeout_s)  # HWTSP: waits for the next sample clock
        except self._daq_error as exc:
            if getattr(exc, "error_code", None) not in LATE_READ_CODES:
                raise RigError(f"NI-DAQmx read failed on {self._s.device}: {exc}") from exc
            late = True  # the newest sample was read all the same
        t_ns = self._clock()
        missed = 0
        if self.hardware_timed:
            try:
                acquired = int(self._ai.in_stream.total_samp_per_chan_acquired)
            except self._daq_error as exc:
                raise RigError(f"NI-DAQmx read failed on {self._s.device}: {exc}") from exc
            missed = max(acquired - self._acquired - 1, 0)
            self._acquired = acquired
            if late and not missed:
                missed = 1
        return float(self._buf[0]), float(self._buf[1]), missed, t_ns

    def write(self, ao_v: float) -> bool:
        try:
            self._writer.write_one_sample(ao_v, timeout=self._s.timeout_s)
        except self._daq_error as exc:
            if getattr(exc, "error_code", None) in LATE_WRITE_CODES:
                return False  # the sample still goes out, one clock late
            raise RigError(f"NI-DAQmx write failed on {self._s.device}: {exc}") from exc
        return True

    def close(self) -> None:
        for name in ("_ai", "_ao"):
            task = getattr(self, name)
            setattr(self, name, None)
            if task is None:
                continue
            try:
                task.close()  # stops the task; the AO keeps its value where ao_idle allows
            except Exception:  # noqa: BLE001 - release the other task all the same
                pass

    def info(self) -> dict[str, Any]:
        return dict(self._info)
