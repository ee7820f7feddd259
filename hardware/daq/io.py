"""The thin seam around NI-DAQmx: volts in, volts out, sample clock. Everything SI lives in `DaqRig`.

`NidaqmxIO` is the only code that calls `nidaqmx`. In hardware-timed single-point mode the AI
task runs on its own sample clock at 1/period and the AO task is clocked by `/<dev>/ai/SampleClock`,
so the output written in one tick goes out on the next clock edge, one period after the inputs
were sampled (a zero-order hold, as the twin). Each `read()` first waits for the next sample
clock with `DAQmxWaitForNextSampleClock`, which reports whether the tick was late; nidaqmx 1.x
does not wrap that call (nor the RealTime properties), so it is reached through nidaqmx's own
loaded library. Late errors are turned into warnings in the task, so a late tick is counted and
the task keeps running.
"""

from __future__ import annotations

import ctypes
from typing import Any, Protocol

import numpy as np

from ..rig import RigError
from .settings import DaqSettings

_LATE_CODES = (209802, -209802, -201027)  # missed sample clock(s): NI-DAQmx warning/error codes


class DaqIO(Protocol):
    """Voltage I/O of a DAQ rig: two analog inputs, one analog output, optional sample clock."""

    def open(self, settings: DaqSettings) -> tuple[float, float]:
        """Create the channels; one on-demand sample (position monitor [V], force sensor [V])."""

    def start(self, ao_v: float) -> bool:
        """Output ao_v [V], then start the timing the settings ask for; True when hardware timed."""

    def read(self) -> tuple[float, float, bool]:
        """(position monitor [V], force sensor [V], late); waits for the sample clock when hardware timed."""

    def write(self, ao_v: float) -> None:
        """Output ao_v [V] (at the next sample clock when hardware timed)."""

    def close(self) -> None:
        """Stop and release the tasks; the output keeps its last value where the device allows; idempotent."""

    def info(self) -> dict[str, Any]:
        """Driver, device and timing facts for the run snapshot."""


class NidaqmxIO:
    """`DaqIO` on NI's `nidaqmx` package (needs the NI-DAQmx driver at run time)."""

    def __init__(self) -> None:
        self._ai: Any = None
        self._ao: Any = None
        self._buf = np.zeros(2)
        self.hardware_timed = False
        self.fallback: str | None = None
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
        s = self._s
        from nidaqmx._lib import c_bool32, lib_importer

        rate = 1.0 / s.period_s
        self._ai.timing.cfg_samp_clk_timing(rate, sample_mode=mode)
        self._ao.timing.cfg_samp_clk_timing(rate, source=f"/{s.device}/ai/SampleClock", sample_mode=mode)
        lib = lib_importer.windll
        handle = lib_importer.task_handle
        conv = lib.DAQmxSetRealTimeConvLateErrorsToWarnings
        conv.argtypes = [handle, c_bool32]
        for task in (self._ai, self._ao):
            self._check(conv(task._handle, True))
        self._wait = lib.DAQmxWaitForNextSampleClock
        self._wait.argtypes = [handle, ctypes.c_double, ctypes.POINTER(c_bool32)]
        self._late = c_bool32(False)
        self._late_ref = ctypes.byref(self._late)
        self._writer.write_one_sample(ao_v, timeout=s.timeout_s)  # the first sample, out at the first edge
        self._ao.start()
        self._ai.start()

    def _check(self, code: int) -> None:
        if code < 0 and code not in _LATE_CODES:
            from nidaqmx.errors import DaqError

            raise DaqError(f"NI-DAQmx error {code}", code)

    def read(self) -> tuple[float, float, bool]:
        late = False
        try:
            if self.hardware_timed:
                code = self._wait(self._ai._handle, self._s.timeout_s, self._late_ref)
                self._check(code)
                late = bool(self._late.value) or code in _LATE_CODES
            self._reader.read_one_sample(self._buf, timeout=self._s.timeout_s)
        except self._daq_error as exc:
            raise RigError(f"NI-DAQmx read failed on {self._s.device}: {exc}") from exc
        return float(self._buf[0]), float(self._buf[1]), late

    def write(self, ao_v: float) -> None:
        try:
            self._writer.write_one_sample(ao_v, timeout=self._s.timeout_s)
        except self._daq_error as exc:
            raise RigError(f"NI-DAQmx write failed on {self._s.device}: {exc}") from exc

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
