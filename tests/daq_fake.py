"""A stand-in for the NI-DAQmx seam (`hardware.daq.DaqIO`): an ideal amplifier, its monitor, a force sensor.

It has its own "true" voltage scales, so a test can give the rig a calibration that differs from
them and see the calibration, not the truth, in what the rig reports. Test helper only.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection
from typing import Any

from hardware import RigError
from hardware.daq import DaqSettings


class FakeDaqIO:
    """Voltages of a piezo amplifier (x = gain·(V − V0)), its position monitor and a force sensor."""

    def __init__(
        self,
        amp_m_per_v: float = 10e-6,
        amp_offset_v: float = 0.2,
        monitor_m_per_v: float = 10e-6,
        monitor_offset_v: float = 0.1,
        position_m: float = 10e-6,
        force_volts: Callable[[float], float] = lambda _x: 0.05,
        hardware_timed: bool = True,
        late_reads: Collection[int] = (),
        fail_read_at: int | None = None,
        read_delay_s: float = 0.0,
    ) -> None:
        self.amp_m_per_v = amp_m_per_v
        self.amp_offset_v = amp_offset_v
        self.monitor_m_per_v = monitor_m_per_v
        self.monitor_offset_v = monitor_offset_v
        self.position_m = position_m
        self.force_volts = force_volts
        self.hardware_timed = hardware_timed
        self.late_reads = set(late_reads)
        self.fail_read_at = fail_read_at
        self.read_delay_s = read_delay_s
        self.settings: DaqSettings | None = None
        self.started_with: float | None = None
        self.written: list[float] = []
        self.reads = 0
        self.opens = 0
        self.closes = 0

    def _monitor_v(self) -> float:
        return self.position_m / self.monitor_m_per_v + self.monitor_offset_v

    def _output(self, volts: float) -> None:
        assert self.settings is not None
        assert self.settings.ao_min_v <= volts <= self.settings.ao_max_v, f"{volts} V outside the AO range"
        self.position_m = self.amp_m_per_v * (volts - self.amp_offset_v)

    def open(self, settings: DaqSettings) -> tuple[float, float]:
        self.settings = settings
        self.opens += 1
        return self._monitor_v(), self.force_volts(self.position_m)

    def start(self, ao_v: float) -> bool:
        self.started_with = ao_v
        self._output(ao_v)
        return self.hardware_timed

    def read(self) -> tuple[float, float, int, int]:
        k = self.reads
        self.reads += 1
        if self.read_delay_s:
            time.sleep(self.read_delay_s)
        if k == self.fail_read_at:
            raise RigError("NI-DAQmx read failed on Dev1: device not responding (-50405)")
        return self._monitor_v(), self.force_volts(self.position_m), int(k in self.late_reads), time.monotonic_ns()

    def write(self, ao_v: float) -> bool:
        self.written.append(ao_v)
        self._output(ao_v)
        return True

    def close(self) -> None:
        self.closes += 1

    def info(self) -> dict[str, Any]:
        return {"driver": "fake", "timing": "hw_single_point" if self.hardware_timed else "on_demand"}
