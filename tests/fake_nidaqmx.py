"""A stand-in for the `nidaqmx` package (1.7, public API only) over a simulated DAQ card. Test helper.

`NidaqmxIO` runs against it unchanged: `install(monkeypatch, card)` puts the fake `nidaqmx`,
`nidaqmx.system`, `nidaqmx.stream_readers` and `nidaqmx.stream_writers` into `sys.modules`, beside
the real package's own `nidaqmx.constants` and `nidaqmx.errors` (pure Python, no driver needed), so
enums and exception types are the real ones. tests/test_daq_clock.py checks that every call the
fake offers has the real signature.

The card misbehaves like hardware:
- its sample clock has a crystal of its own, `ppm` off the host clock's rate, and starts when the
  AI task starts; in hardware-timed single point (HWTSP) a read waits for the next edge, and a read
  that comes after the following edge gets the newest sample and NI-DAQmx's late error -209800;
  `total_samp_per_chan_acquired` counts the edges;
- the AO task clocked by the AI's sample clock puts out, at each edge, the sample written since
  the previous one; an edge that passes with no new sample is a late write (-209801 on the next);
- the state machine the driver enforces: timing only on a stopped task (-200479), an HWTSP read
  only on a started task (-200473), values inside the channel's range (-200561), the AO armed
  before the AI clock starts;
- faults on demand: an error code at the n-th read or write, a device that stops answering until
  it is plugged in again (-201003, as when a USB or Ethernet chassis drops), a stalled host.

Time is either the host's (`HostClock`: reads really wait) or simulated (`SimClock`: waits and the
loop's sleeps move a clock that nothing else moves, each read and write costs `cost_ns`, and each
wake-up after an edge takes a seeded random latency), so ten minutes of a 1 kHz loop run in seconds.
"""

from __future__ import annotations

import math
import sys
import time
import types
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import nidaqmx.constants as real_constants
import nidaqmx.errors as real_errors

DaqError = real_errors.DaqError
DaqReadError = real_errors.DaqReadError
DaqWriteError = real_errors.DaqWriteError
AcquisitionType = real_constants.AcquisitionType
SampleTimingType = real_constants.SampleTimingType

LATE_READ = -209800
LATE_WRITE = -209801
DEVICE_GONE = -201003
TRANSFER_ABORTED = -50405


# -- clocks ---------------------------------------------------------------------------------------
class HostClock:
    """The host's own clock; waits really wait (sleeping, then spinning the last 100 µs)."""

    simulated = False

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def wait_until(self, t_ns: int) -> None:
        remaining = t_ns - time.monotonic_ns()
        if remaining > 100_000:
            time.sleep((remaining - 100_000) * 1e-9)
        while time.monotonic_ns() < t_ns:
            pass

    def wake(self) -> None:
        pass

    def cost(self) -> None:
        pass


class SimClock:
    """A host clock that moves only when waited on or slept on, plus a cost per I/O call and a wake-up latency.

    `latency_ns(rng)` draws the time from an edge to the read returning; `cost_ns` is charged at each
    read and write (the loop's own computing between them)."""

    simulated = True

    def __init__(self, cost_ns: int = 60_000, latency_ns: Callable[[np.random.Generator], int] | None = None,
                 seed: int = 7, start_ns: int = 1_000_000_000_000) -> None:
        self.t = start_ns
        self.cost_ns = cost_ns
        self.rng = np.random.default_rng(seed)
        self.latency_ns = latency_ns or (lambda rng: 8_000 + int(rng.exponential(6_000)))
        self.latencies: list[int] = []

    def now_ns(self) -> int:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0, math.ceil(seconds * 1e9))

    def wait_until(self, t_ns: int) -> None:
        if t_ns > self.t:
            self.t = t_ns

    def wake(self) -> None:
        lat = self.latency_ns(self.rng)
        self.latencies.append(lat)
        self.t += lat

    def cost(self) -> None:
        self.t += self.cost_ns

    def stall(self, seconds: float) -> None:
        """The host was busy elsewhere for this long (a page fault storm, another process at a higher priority)."""
        self.t += round(seconds * 1e9)


# -- the card -------------------------------------------------------------------------------------
class FakeCard:
    """One simulated DAQ card: piezo amplifier on an AO, its position monitor and a force sensor on AIs.

    The physics are a piezo amplifier x = amp_m_per_v·(V − amp_offset_v) reached at the clock edge the
    sample goes out on, a monitor of the same position, and `force_volts(x)` for the sensor.
    """

    def __init__(self, clock: HostClock | SimClock, name: str = "Dev1", product: str = "PCIe-6361",
                 serial: int = 0x1A2B3C, ppm: float = 0.0, amp_m_per_v: float = 10e-6, amp_offset_v: float = 0.0,
                 monitor_m_per_v: float = 10e-6, monitor_offset_v: float = 0.0, position_m: float = 20e-6,
                 force_volts: Callable[[float], float] = lambda _x: 0.0, hwtsp: bool = True) -> None:
        self.clock = clock
        self.name = name
        self.product = product
        self.serial = serial
        self.ppm = ppm
        self.amp_m_per_v, self.amp_offset_v = amp_m_per_v, amp_offset_v
        self.monitor_m_per_v, self.monitor_offset_v = monitor_m_per_v, monitor_offset_v
        self.position_m = position_m
        self.force_volts = force_volts
        self.hwtsp = hwtsp
        self.present = True
        self.fail_read: dict[int, int] = {}
        """read index → error code raised by that read (once)."""
        self.fail_write: dict[int, int] = {}
        self.gone_at_read: int | None = None
        """From this read on the device does not answer (-201003) until `plug_in()`."""
        self.stall_at_read: dict[int, float] = {}
        """read index → seconds the host stalls just before it (SimClock)."""
        self.reads = 0
        self.writes = 0
        self.tasks_created = 0
        # sample clock, when running
        self.period_ns = 0.0
        self.clock_start_ns: int | None = None
        self.last_read_edge = 0
        self.read_edges: list[int] = []
        """Edge index each HWTSP read returned the sample of."""
        self.edges_without_write = 0
        self._pending_v: float | None = None
        self._ao_edge = 0
        self.ao_armed = False
        self.ao_started_after_clock = False

    # truth
    def monitor_v(self) -> float:
        return self.position_m / self.monitor_m_per_v + self.monitor_offset_v

    def output(self, volts: float) -> None:
        self.position_m = self.amp_m_per_v * (volts - self.amp_offset_v)

    def plug_in(self) -> None:
        self.present = True
        self.gone_at_read = None

    def check_present(self) -> None:
        if not self.present:
            raise DaqError(f"Device cannot be accessed. Device: {self.name}", DEVICE_GONE)

    # sample clock
    def start_clock(self, rate_hz: float) -> None:
        self.period_ns = 1e9 / rate_hz * (1.0 - self.ppm * 1e-6)  # a crystal fast by ppm ticks sooner
        self.clock_start_ns = self.clock.now_ns()
        self.last_read_edge = 0
        self._ao_edge = 0
        if not self.ao_armed:
            self.ao_started_after_clock = True

    def stop_clock(self) -> None:
        self.clock_start_ns = None
        self.ao_armed = False

    def edge_ns(self, n: int) -> int:
        assert self.clock_start_ns is not None
        return self.clock_start_ns + round(n * self.period_ns)

    def edges_passed(self) -> int:
        """Edges of the sample clock at or before now (edge 1 comes one period after the start)."""
        if self.clock_start_ns is None:
            return 0
        return int((self.clock.now_ns() - self.clock_start_ns) // self.period_ns)

    def _ao_catch_up(self, upto: int) -> None:
        """Put out the AO samples of every edge up to `upto`: the newest written sample, once."""
        while self._ao_edge < upto:
            self._ao_edge += 1
            if self._pending_v is None:
                self.edges_without_write += 1
            else:
                self.output(self._pending_v)
                self._pending_v = None

    def hwtsp_read(self) -> tuple[int, bool]:
        """Wait for the next edge after the last read's; (edge read, late)."""
        want = self.last_read_edge + 1
        if self.edges_passed() >= want + 1:  # the following edge has come too: late, newest sample
            got, late = self.edges_passed(), True
        else:
            self.clock.wait_until(self.edge_ns(want))
            self.clock.wake()
            got, late = want, False
        self._ao_catch_up(got)
        self.last_read_edge = got
        self.read_edges.append(got)
        return got, late

    def hwtsp_write(self, volts: float) -> bool:
        """Queue the sample for the next edge; False if the edge it was meant for has passed already."""
        passed = self.edges_passed()
        late = passed > self.last_read_edge
        self._ao_catch_up(passed)
        self._pending_v = volts
        return not late


_cards: dict[str, FakeCard] = {}


def _card_of(physical_channel: str) -> tuple[FakeCard, str]:
    device, _, line = physical_channel.lstrip("/").partition("/")
    card = _cards.get(device)
    if card is None:
        raise DaqError(f"Device identifier is invalid. Device Specified: {device}", -200220)
    return card, line


# -- nidaqmx.system -------------------------------------------------------------------------------
class _DriverVersion:
    major_version, minor_version, update_version = 2025, 3, 0


class _Device:
    def __init__(self, name: str) -> None:
        self.name = name

    def _card(self) -> FakeCard:
        card = _cards.get(self.name)
        if card is None:
            raise DaqError(f"Device identifier is invalid. Device Specified: {self.name}", -200220)
        card.check_present()
        return card

    @property
    def product_type(self) -> str:
        return self._card().product

    @property
    def serial_num(self) -> int:
        return self._card().serial


class _Devices:
    def __getitem__(self, name: str) -> _Device:
        return _Device(name)


class System:
    @staticmethod
    def local() -> System:
        return System()

    @property
    def driver_version(self) -> _DriverVersion:
        return _DriverVersion()

    @property
    def devices(self) -> _Devices:
        return _Devices()


# -- nidaqmx.Task ---------------------------------------------------------------------------------
class _Channel:
    def __init__(self, task: Task, line: str, min_val: float, max_val: float) -> None:
        self.task, self.line, self.min_val, self.max_val = task, line, min_val, max_val
        self.ao_idle_output_behavior: Any = None


class AIChannelCollection:
    def __init__(self, task: Task) -> None:
        self._task = task

    def add_ai_voltage_chan(self, physical_channel: str, name_to_assign_to_channel: str = "",
                            terminal_config: Any = real_constants.TerminalConfiguration.DEFAULT, min_val: float = -5.0,
                            max_val: float = 5.0, units: Any = real_constants.VoltageUnits.VOLTS,
                            custom_scale_name: str = "") -> _Channel:
        return self._task._add(physical_channel, "ai", min_val, max_val)


class AOChannelCollection:
    def __init__(self, task: Task) -> None:
        self._task = task

    def add_ao_voltage_chan(self, physical_channel: str, name_to_assign_to_channel: str = "", min_val: float = -10.0,
                            max_val: float = 10.0, units: Any = real_constants.VoltageUnits.VOLTS,
                            custom_scale_name: str = "") -> _Channel:
        return self._task._add(physical_channel, "ao", min_val, max_val)


class Timing:
    def __init__(self, task: Task) -> None:
        self._task = task

    def cfg_samp_clk_timing(self, rate: float, source: str = "", active_edge: Any = real_constants.Edge.RISING,
                            sample_mode: Any = AcquisitionType.FINITE, samps_per_chan: int = 1000) -> None:
        task = self._task
        task._check()
        if task.running:
            raise DaqError("Specified operation cannot be performed while the task is running.", -200479)
        if sample_mode is AcquisitionType.HW_TIMED_SINGLE_POINT and not task.card.hwtsp:
            raise DaqError("Requested value is not a supported value for this property. Property: "
                           "DAQmx_SampQuant_SampMode", -200077)
        if task.kind == "ao" and source and source != f"/{task.card.name}/ai/SampleClock":
            raise DaqError(f"Source terminal to be routed could not be found on the device: {source}", -89120)
        task.rate_hz, task.mode, task.source = rate, sample_mode, source

    @property
    def samp_timing_type(self) -> Any:
        return SampleTimingType.ON_DEMAND if self._task.mode is None else SampleTimingType.SAMPLE_CLOCK

    @samp_timing_type.setter
    def samp_timing_type(self, val: Any) -> None:
        if self._task.running:
            raise DaqError("Specified operation cannot be performed while the task is running.", -200479)
        if val is SampleTimingType.ON_DEMAND:
            self._task.mode = None


class InStream:
    def __init__(self, task: Task) -> None:
        self._task = task

    @property
    def total_samp_per_chan_acquired(self) -> int:
        task = self._task
        task._check()
        return task.card.edges_passed() if task.running and task.mode is not None else 0


class OutStream:
    def __init__(self, task: Task) -> None:
        self._task = task


class Task:
    def __init__(self, new_task_name: str = "", *, grpc_options: Any = None) -> None:
        self.name = new_task_name
        self.card: FakeCard = None  # type: ignore[assignment]
        self.kind = ""
        self.channels: list[_Channel] = []
        self.running = False
        self.closed = False
        self.rate_hz = 0.0
        self.mode: Any = None  # None: on demand
        self.source = ""
        self._ai = AIChannelCollection(self)
        self._ao = AOChannelCollection(self)
        self._timing = Timing(self)
        self._in = InStream(self)
        self._out = OutStream(self)

    def _add(self, physical_channel: str, kind: str, min_val: float, max_val: float) -> _Channel:
        card, line = _card_of(physical_channel)
        card.check_present()
        if not line.startswith(kind):
            raise DaqError(f"Physical channel specified does not exist on this device: {physical_channel}", -200170)
        if self.kind and self.kind != kind:
            raise DaqError("Task cannot contain a channel of a different type.", -200559)
        if self.card is None:
            card.tasks_created += 1
        self.card, self.kind = card, kind
        ch = _Channel(self, line, min_val, max_val)
        self.channels.append(ch)
        return ch

    @property
    def ai_channels(self) -> AIChannelCollection:
        return self._ai

    @property
    def ao_channels(self) -> AOChannelCollection:
        return self._ao

    @property
    def timing(self) -> Timing:
        return self._timing

    @property
    def in_stream(self) -> InStream:
        return self._in

    @property
    def out_stream(self) -> OutStream:
        return self._out

    def _check(self) -> None:
        if self.closed:
            raise DaqError("Task specified is invalid or does not exist.", -200088)
        if self.card is not None:
            self.card.check_present()

    def start(self) -> None:
        self._check()
        if self.running:
            return
        self.running = True
        if self.mode is AcquisitionType.HW_TIMED_SINGLE_POINT:
            if self.kind == "ai":
                self.card.start_clock(self.rate_hz)
            else:
                self.card.ao_armed = True

    def stop(self) -> None:
        self._check()
        if self.running and self.mode is AcquisitionType.HW_TIMED_SINGLE_POINT and self.kind == "ai":
            self.card.stop_clock()
        self.running = False

    def close(self) -> None:
        if self.closed:
            return
        if self.running and self.card is not None and self.kind == "ai":
            self.card.stop_clock()
        self.running = False
        self.closed = True


# -- nidaqmx.stream_readers / stream_writers -------------------------------------------------------
def _fault(card: FakeCard, table: dict[int, int], index: int) -> None:
    if card.gone_at_read is not None and card.reads >= card.gone_at_read:
        card.present = False
    card.check_present()
    code = table.pop(index, None)
    if code is not None:
        raise DaqError(f"NI-DAQmx error {code} (injected)", code)


class AnalogMultiChannelReader:
    def __init__(self, task_in_stream: InStream) -> None:
        self._task = task_in_stream._task

    def read_one_sample(self, data: np.ndarray, timeout: float = 10) -> None:
        task = self._task
        task._check()
        card = task.card
        k = card.reads
        if isinstance(card.clock, SimClock) and k in card.stall_at_read:
            card.clock.stall(card.stall_at_read.pop(k))
        _fault(card, card.fail_read, k)
        card.reads += 1
        card.clock.cost()
        late = False
        if task.mode is AcquisitionType.HW_TIMED_SINGLE_POINT:
            if not task.running:
                raise DaqError("Read cannot be performed when the auto start input to DAQmx Read is false and the "
                               "task is not running or committed.", -200473)
            _, late = card.hwtsp_read()
        data[0] = card.monitor_v()
        data[1] = card.force_volts(card.position_m)
        if late:
            raise DaqReadError("DAQmx Read did not complete before the arrival of the next sample clock.",
                               LATE_READ, 1)


class AnalogSingleChannelWriter:
    def __init__(self, task_out_stream: OutStream, auto_start: Any = None) -> None:
        self._task = task_out_stream._task
        self._auto_start = bool(auto_start)

    def write_one_sample(self, data: float, timeout: float = 10) -> None:
        task = self._task
        task._check()
        card = task.card
        ch = task.channels[0]
        if not ch.min_val <= data <= ch.max_val:
            raise DaqError(f"Attempted writing analog data that is too large or too small: {data} V", -200561)
        _fault(card, card.fail_write, card.writes)
        card.writes += 1
        card.clock.cost()
        if task.mode is AcquisitionType.HW_TIMED_SINGLE_POINT and card.clock_start_ns is not None:
            if not card.hwtsp_write(data):
                raise DaqWriteError("DAQmx Write did not complete before the arrival of the next sample clock.",
                                    LATE_WRITE, 1)
        elif task.mode is AcquisitionType.HW_TIMED_SINGLE_POINT:
            card._pending_v = data  # the first sample, out at the first edge
        elif task.running or self._auto_start:
            card.output(data)
        else:
            raise DaqError("Write cannot be performed when the task is not started, the sample timing type is "
                           "on demand, and auto start is false.", -200846)


# -- installing ------------------------------------------------------------------------------------
def install(monkeypatch: pytest.MonkeyPatch, *cards: FakeCard) -> None:
    """Make `import nidaqmx` give this fake, with these cards on the system."""
    _cards.clear()
    for card in cards:
        _cards[card.name] = card
    root = types.ModuleType("nidaqmx")
    system = types.ModuleType("nidaqmx.system")
    readers = types.ModuleType("nidaqmx.stream_readers")
    writers = types.ModuleType("nidaqmx.stream_writers")
    system.System = System  # type: ignore[attr-defined]
    readers.AnalogMultiChannelReader = AnalogMultiChannelReader  # type: ignore[attr-defined]
    writers.AnalogSingleChannelWriter = AnalogSingleChannelWriter  # type: ignore[attr-defined]
    root.Task = Task  # type: ignore[attr-defined]
    root.system = system  # type: ignore[attr-defined]
    root.constants = real_constants  # type: ignore[attr-defined]
    root.errors = real_errors  # type: ignore[attr-defined]
    root.stream_readers = readers  # type: ignore[attr-defined]
    root.stream_writers = writers  # type: ignore[attr-defined]
    for name, mod in (("nidaqmx", root), ("nidaqmx.system", system), ("nidaqmx.stream_readers", readers),
                      ("nidaqmx.stream_writers", writers), ("nidaqmx.constants", real_constants),
                      ("nidaqmx.errors", real_errors)):
        monkeypatch.setitem(sys.modules, name, mod)
