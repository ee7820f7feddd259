"""A PI GCS 2 controller on a real TCP socket (127.0.0.1, free port), for the GCS backend's tests.

It speaks the GCS 2 ASCII protocol as the command reference describes: one command per
LF-terminated line; commands without `?` give no answer; a query's answer is `item=value`, with
the lines of a multi-item answer joined by " \\n" (space before LF) and the last ending in a bare
LF; the controller stores only the last error, which `ERR?` reports and resets to 0; a command or
query that fails sets the error and sends nothing. `MOV` with the servo off sets error 5, outside
TMN/TMX error 7 (no axis moves then); an unknown axis error 15, an unknown channel error 23, bad
arguments error 1, an unknown command error 2, `HLT`/`STP` error 10; switching the servo on sets
the target to the present position. `OVF?` reports 1 for an axis in overflow.

Models (`model=`): an E-709 (one axis; input signal channel 1 its position sensor, 2 the analog
input), an E-727 (axes 1–3; channels 1–3 their position sensors, 4–7 analog inputs) or an E-754
(one axis; channel 1 its sensor, 2 an analog input). A position-sensor channel reads its axis'
position in µm; the analog input the force sensor is wired to (`force_input_channel`, the model's
first analog input by default) reads `analog_input(position of axis 1 [µm])` volts (TSP?, scaled
to volts), the others read 0 V.

Like hardware, it can be imperfect:

- `servo=ServoDynamics(f_n_hz, zeta)`: in closed loop the position follows the target as an
  underdamped second-order system (default: it reaches the target at once);
- `position_noise_um`, `analog_noise_v`: Gaussian noise on every sensor reading (seeded);
- `inject(kind, after_n_queries=n, ...)`: a fault at the (n+1)-th query from now (see `inject`).

`clock` (default `time.monotonic`) drives the servo dynamics; a test may pass its own to step
time by hand. `start()` serves on a TCP port; `start_serial(baudrate)` on a pseudo-terminal as an
RS-232 line whose bytes take 10 bits each (what an E-709, which has no TCP, really offers). Test
helper only.
"""

from __future__ import annotations

import datetime
import math
import random
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hardware.calibration import Calibration

AXIS = "1"
ANALOG_TARGET_PARAM = 0x06000500

FAULT_KINDS = ("late", "merged", "split", "drop", "garbled", "ovf", "err")


@dataclass(frozen=True)
class SimModel:
    """Channel layout and identity of a simulated controller model."""

    axes: tuple[str, ...]
    sensor_channels: tuple[int, ...]
    """input signal channels that are position sensors; channel k belongs to the k-th axis."""
    analog_inputs: tuple[int, ...]
    idn: str


MODELS: dict[str, SimModel] = {
    "E-709": SimModel(("1",), (1,), (2,), "(c)2024 Physik Instrumente (PI) GmbH & Co. KG, E-709.CRG, 0123456789, 01.240"),
    "E-727": SimModel(
        ("1", "2", "3"), (1, 2, 3), (4, 5, 6, 7), "(c)2019 Physik Instrumente (PI) GmbH & Co. KG, E-727, 0119012345, 13.21.00.09"
    ),
    "E-754": SimModel(("1",), (1,), (2,), "(c)2022 Physik Instrumente (PI) GmbH & Co. KG, E-754.1CD, 0122034567, 02.001"),
}


@dataclass(frozen=True)
class ServoDynamics:
    """Closed-loop response of the axis: x'' = ω²(target − x) − 2ζω x' with ω = 2π f_n (0 < ζ < 1)."""

    f_n_hz: float = 300.0
    zeta: float = 0.6

    def __post_init__(self) -> None:
        if not (self.f_n_hz > 0 and 0 < self.zeta < 1):
            raise ValueError("ServoDynamics needs f_n_hz > 0 and 0 < zeta < 1")


@dataclass
class _Axis:
    position_um: float
    target_um: float
    velocity_um_s: float = 0.0
    servo: bool = False
    analog_target_channel: int = 0
    t_s: float = 0.0


@dataclass
class _Fault:
    kind: str
    countdown: int
    command: str | None
    options: dict[str, Any] = field(default_factory=dict)


class GcsSimulator:
    """A GCS 2 controller model on 127.0.0.1: axes, input signal channels, servo, travel limits, faults."""

    def __init__(
        self,
        tmn_um: float = 0.0,
        tmx_um: float = 100.0,
        channels: int | None = None,
        position_um: float = 10.0,
        analog_input: Callable[[float], float] | None = None,
        analog_target_channel: int = 0,
        csv: str = "2.0",
        idn: str | None = None,
        *,
        model: str = "E-709",
        force_input_channel: int | None = None,
        servo: ServoDynamics | None = None,
        position_noise_um: float = 0.0,
        analog_noise_v: float = 0.0,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.model = MODELS[model]
        self.model_name = model
        self.tmn_um = tmn_um
        self.tmx_um = tmx_um
        self.channels = channels if channels is not None else max(self.model.analog_inputs)
        self.sensor_channels = self.model.sensor_channels
        self.analog_inputs = tuple(range(len(self.sensor_channels) + 1, self.channels + 1))
        self.force_input_channel = force_input_channel or (self.analog_inputs[0] if self.analog_inputs else 0)
        self.clock = clock
        now = clock()
        self.axes = {a: _Axis(position_um, position_um, t_s=now) for a in self.model.axes}
        self.axes[AXIS].analog_target_channel = analog_target_channel
        self.dynamics = servo
        self.position_noise_um = position_noise_um
        self.analog_noise_v = analog_noise_v
        self._rng = random.Random(seed)
        self.error = 0
        self.sticky_error = 0
        """reported by every ERR? (and not reset by it) until `clear("err")`."""
        self.overflow = False
        self.analog_input = analog_input or (lambda _x: 0.0)
        self.input_range_v = 10.0
        self.analog_target_v = 0.0
        """Voltage on the analog input an axis' 'ADC Channel for Target' names (set by `set_analog_target_volts`)."""
        self.analog_target_um_per_v = tmx_um / 10.0
        self.channel_params: dict[int, dict[int, float]] = {
            0x02000200: {},  # input signal channel's mechanics linearisation offset (0 unless set)
            0x02000300: {c: 1.0 for c in range(1, self.channels + 1)},  # and its gain
        }
        """Parameters of the input signal channels that `SPA? <channel> <param>` reads (channel → value)."""
        """The analog control input's scale: 0..10 V over 0..TMX (PI's default input scaling)."""
        self.csv = csv
        self.idn = idn or self.model.idn
        self.reply_delay_s = 0.0
        self.received: list[str] = []
        self.moves_um: list[float] = []
        self.faults_hit: list[str] = []
        """each injected fault, by kind, once it has happened."""
        self.queries = 0
        self.lock = threading.Lock()
        self._faults: list[_Fault] = []
        self._held: bytes | None = None
        self._server: socket.socket | None = None
        self._clients: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._quit = threading.Event()
        self.port = 0

    # -- axis 1, as the single-axis tests see it -------------------------------------------
    @property
    def position_um(self) -> float:
        """Position of axis 1 now [µm] (no noise)."""
        ax = self.axes[AXIS]
        return self._state_at(ax, self.clock())[0]

    @position_um.setter
    def position_um(self, value: float) -> None:
        ax = self.axes[AXIS]
        ax.position_um, ax.velocity_um_s, ax.t_s = value, 0.0, self.clock()

    @property
    def target_um(self) -> float:
        return self.axes[AXIS].target_um

    @property
    def servo(self) -> bool:
        return self.axes[AXIS].servo

    @servo.setter
    def servo(self, on: bool) -> None:
        self.axes[AXIS].servo = on

    @property
    def analog_target_channel(self) -> int:
        return self.axes[AXIS].analog_target_channel

    @analog_target_channel.setter
    def analog_target_channel(self, channel: int) -> None:
        self.axes[AXIS].analog_target_channel = channel

    def set_analog_target_volts(self, volts: float) -> None:
        """Drive the analog control input (a DAQ's output wired to it): an axis whose 'ADC Channel for Target'
        is non-zero and whose servo is on takes volts × analog_target_um_per_v as its target, within TMN..TMX."""
        with self.lock:
            now = self.clock()
            self.analog_target_v = volts
            for ax in self.axes.values():
                if ax.analog_target_channel and ax.servo:
                    self._advance(ax, now)
                    ax.target_um = min(max(volts * self.analog_target_um_per_v, self.tmn_um), self.tmx_um)
                    if self.dynamics is None:
                        ax.position_um, ax.velocity_um_s = ax.target_um, 0.0

    # -- faults ---------------------------------------------------------------------------
    def inject(self, kind: str, after_n_queries: int = 0, *, command: str | None = None, **options: Any) -> None:
        """Make the (after_n_queries + 1)-th query from now (of `command` only, e.g. "POS?", if given) fail:

        - `late`: its answer goes out `delay_s` (0.5) later; answers to later queries follow it in order;
        - `merged`: its answer is held back and sent in one TCP segment with the next query's answer;
        - `split`: its answer goes out in `parts` (3) segments, `pause_s` (0.02) apart;
        - `drop`: it is never answered;
        - `garbled`: its answer's digits arrive as letters (a corrupted line the parser cannot read);
        - `ovf`: from it on, `OVF?` reports 1 for every axis, until `clear("ovf")`;
        - `err`: at it the controller stores error `code` (1); with `sticky=True` every `ERR?` reports
          the code until `clear("err")`.

        The one-shot faults (late, merged, split, drop, garbled) happen once; `faults_hit` lists each
        once it has happened (a late, split or garbled answer once it is out).
        """
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r}; one of {', '.join(FAULT_KINDS)}")
        if after_n_queries < 0:
            raise ValueError("after_n_queries must be >= 0")
        with self.lock:
            self._faults.append(_Fault(kind, after_n_queries, command.upper() if command else None, options))

    def clear(self, kind: str | None = None) -> None:
        """Heal: forget pending faults (of `kind`, or all) and leave the overflow / sticky error state."""
        with self.lock:
            self._faults = [f for f in self._faults if kind is not None and f.kind != kind]
            if kind in (None, "ovf"):
                self.overflow = False
            if kind in (None, "err"):
                self.sticky_error = 0

    def _due_fault(self, cmd: str) -> _Fault | None:
        """The fault this query triggers, if any (called under the lock, once per query)."""
        hit: _Fault | None = None
        for f in list(self._faults):
            if f.command is not None and f.command != cmd:
                continue
            if f.countdown > 0:
                f.countdown -= 1
                continue
            self._faults.remove(f)
            if f.kind == "ovf":
                self.overflow = True
                self.faults_hit.append("ovf")
            elif f.kind == "err":
                code = int(f.options.get("code", 1))
                self.error = code
                if f.options.get("sticky"):
                    self.sticky_error = code
                self.faults_hit.append("err")
            elif hit is None:
                hit = f
            else:
                self._faults.insert(0, f)  # one reply fault per query; the next query takes it
        return hit

    # -- server ---------------------------------------------------------------------------
    def start(self, port: int = 0) -> int:
        """Listen on 127.0.0.1 at `port` (0: a free one); returns the port."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(4)
        srv.settimeout(0.1)
        self._server = srv
        self.port = srv.getsockname()[1]
        t = threading.Thread(target=self._accept, name="gcs-sim-accept", daemon=True)
        t.start()
        self._threads.append(t)
        return self.port

    def start_serial(self, baudrate: int = 115200) -> str:
        """Serve on a pseudo-terminal as an RS-232 link at `baudrate` (8N1: 10 bits a byte, both ways);
        returns the device path a client opens as its serial port."""
        import os
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        self.serial_path = os.ttyname(slave)
        self._pty = (master, slave)
        conn = _SerialWire(master, baudrate, self._quit)
        self._clients.append(conn)  # type: ignore[arg-type]
        t = threading.Thread(target=self._serve, args=(conn,), name="gcs-sim-serial", daemon=True)
        t.start()
        self._threads.append(t)
        return self.serial_path

    def stop(self) -> None:
        """Close the listener and every client; join the threads (bounded)."""
        self._quit.set()
        if self._server is not None:
            self._server.close()
        self.drop_clients()
        for t in self._threads:
            t.join(2.0)

    def __enter__(self) -> GcsSimulator:
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float = 2.0) -> bool:
        """Wait (bounded) until the lines sent so far have been handled and `predicate()` holds."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                if predicate():
                    return True
            time.sleep(1e-3)
        return False

    def drop_clients(self) -> None:
        """Close every open connection, as a controller that lost power would."""
        for c in list(self._clients):
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()
        self._clients.clear()

    def _accept(self) -> None:
        assert self._server is not None
        while not self._quit.is_set():
            try:
                conn, _ = self._server.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(0.1)
            self._clients.append(conn)
            t = threading.Thread(target=self._serve, args=(conn,), name="gcs-sim-client", daemon=True)
            t.start()
            self._threads.append(t)

    def _serve(self, conn: socket.socket) -> None:
        buf = b""
        while not self._quit.is_set():
            try:
                chunk = conn.recv(4096)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                text = line.decode("cp1252").strip()
                fault = None
                if text.split(" ", 1)[0].endswith("?"):
                    with self.lock:
                        self.queries += 1
                        fault = self._due_fault(text.split(" ", 1)[0].upper())
                answer = self.handle(text)
                if answer is not None and not self._reply(conn, answer, fault):
                    return

    def _reply(self, conn: socket.socket, answer: str, fault: _Fault | None) -> bool:
        """Send one answer, misbehaving as `fault` says; False once the connection is gone."""
        data = answer.encode("cp1252")
        pieces = [data]
        if fault is not None:
            opts = fault.options
            if fault.kind in ("drop", "merged"):
                if fault.kind == "merged":
                    self._held = (self._held or b"") + data
                self.faults_hit.append(fault.kind)
                return True
            if fault.kind == "late":
                if self._quit.wait(float(opts.get("delay_s", 0.5))):
                    return False
            elif fault.kind == "garbled":
                pieces = [answer.translate(_GARBLE).encode("cp1252")]
            elif fault.kind == "split":
                n = max(2, min(int(opts.get("parts", 3)), len(data)))
                cuts = [round(i * len(data) / n) for i in range(n + 1)]
                pieces = [data[cuts[i] : cuts[i + 1]] for i in range(n)]
        if self._held is not None:
            pieces[0], self._held = self._held + pieces[0], None
        if self.reply_delay_s and self._quit.wait(self.reply_delay_s):
            return False
        for i, piece in enumerate(pieces):
            if i and self._quit.wait(float(fault.options.get("pause_s", 0.02)) if fault else 0.0):
                return False
            try:
                conn.sendall(piece)
            except OSError:
                return False
        if fault is not None:
            self.faults_hit.append(fault.kind)  # late, split, garbled: once the answer is out
        return True

    # -- GCS ------------------------------------------------------------------------------
    def handle(self, line: str) -> str | None:
        """The answer to one command line (None: no answer)."""
        with self.lock:
            self.received.append(line)
            if not line:
                return None
            parts = line.split()
            cmd, args = parts[0].upper(), parts[1:]
            try:
                return self._dispatch(cmd, args)
            except _Fail as fail:
                self.error = fail.code
                return None

    def _dispatch(self, cmd: str, args: list[str]) -> str | None:
        now = self.clock()
        if cmd == "*IDN?":
            return self.idn + "\n"
        if cmd == "CSV?":
            return self.csv + "\n"
        if cmd == "ERR?":
            code, self.error = self.sticky_error or self.error, 0
            return f"{code}\n"
        if cmd == "SAI?":
            if args not in ([], ["ALL"]):
                raise _Fail(1)
            return " \n".join(self.model.axes) + "\n"
        if cmd == "TSC?":
            return f"{self.channels}\n"
        if cmd == "SVO":
            pairs = self._pairs(args)
            for _, v in pairs:
                if v not in ("0", "1"):
                    raise _Fail(1)
            for a, v in pairs:
                ax = self._advance(self.axes[a], now)
                on = v == "1"
                if on and not ax.servo:
                    ax.target_um = ax.position_um
                    ax.velocity_um_s = 0.0
                ax.servo = on
            return None
        if cmd == "MOV":
            pairs = self._pairs(args)
            values = [(a, self._float(v)) for a, v in pairs]
            if not all(self.axes[a].servo for a, _ in values):
                raise _Fail(5)
            if any(not (self.tmn_um <= v <= self.tmx_um) for _, v in values):
                raise _Fail(7)
            for a, v in values:
                ax = self._advance(self.axes[a], now)
                ax.target_um = v
                if self.dynamics is None:
                    ax.position_um, ax.velocity_um_s = v, 0.0
            self.moves_um.append(values[-1][1])
            return None
        if cmd in ("HLT", "STP"):
            for a in self._axes(args) if cmd == "HLT" else list(self.axes):
                ax = self._advance(self.axes[a], now)
                ax.target_um, ax.velocity_um_s = ax.position_um, 0.0
            self.error = 10
            return None
        axis_queries: dict[str, Callable[[str], str]] = {
            "POS?": lambda a: self._num(self._advance(self.axes[a], now).position_um + self._noise(self.position_noise_um)),
            "MOV?": lambda a: self._num(self.axes[a].target_um),
            "TMN?": lambda _a: self._num(self.tmn_um),
            "TMX?": lambda _a: self._num(self.tmx_um),
            "SVO?": lambda a: "1" if self.axes[a].servo else "0",
            "ONT?": lambda a: "1" if abs(self._advance(self.axes[a], now).position_um - self.axes[a].target_um) < 1e-3 else "0",
            "OVF?": lambda _a: "1" if self.overflow else "0",
        }
        if cmd in axis_queries:
            axes = self._axes(args)
            return self._answer([(a, axis_queries[cmd](a)) for a in axes])
        if cmd in ("TSP?", "TNS?"):
            chans = self._channels(args)
            return self._answer([(str(c), self._num(self._input(c, now, normalised=cmd == "TNS?"))) for c in chans])
        if cmd == "SPA?":
            if len(args) != 2:
                raise _Fail(1)
            param = int(args[1], 0)
            if param in self.channel_params:  # a parameter of an input signal channel
                (c,) = self._channels(args[:1])
                return f"{c} 0x{param:08X}={self._num(self.channel_params[param].get(c, 0.0))}\n"
            (a,) = self._axes(args[:1])
            if param != ANALOG_TARGET_PARAM:
                raise _Fail(54)
            return f"{a} 0x{ANALOG_TARGET_PARAM:08X}={self.axes[a].analog_target_channel}\n"
        raise _Fail(2)

    # -- physics --------------------------------------------------------------------------
    def _state_at(self, ax: _Axis, now: float) -> tuple[float, float]:
        """(position [µm], velocity [µm/s]) of an axis at `now`, from its state at ax.t_s (exact for a constant target)."""
        dyn = self.dynamics
        dt = now - ax.t_s
        if dyn is None or not ax.servo or dt <= 0:
            return ax.position_um, ax.velocity_um_s
        w = 2 * math.pi * dyn.f_n_hz
        sigma, wd = dyn.zeta * w, w * math.sqrt(1 - dyn.zeta**2)
        e0, v0 = ax.position_um - ax.target_um, ax.velocity_um_s
        decay, c, s = math.exp(-sigma * dt), math.cos(wd * dt), math.sin(wd * dt)
        e = decay * (e0 * c + (v0 + sigma * e0) / wd * s)
        v = decay * (v0 * c - (w * w * e0 + sigma * v0) / wd * s)
        return ax.target_um + e, v

    def _advance(self, ax: _Axis, now: float) -> _Axis:
        ax.position_um, ax.velocity_um_s = self._state_at(ax, now)
        ax.t_s = now
        return ax

    def _noise(self, sigma: float) -> float:
        return self._rng.gauss(0.0, sigma) if sigma > 0 else 0.0

    def _input(self, channel: int, now: float, normalised: bool) -> float:
        if channel in self.sensor_channels:
            axis = self.model.axes[self.sensor_channels.index(channel)]
            x = self._advance(self.axes[axis], now).position_um + self._noise(self.position_noise_um)
            return 100.0 * x / self.tmx_um if normalised else x
        volts = self._noise(self.analog_noise_v)
        if channel == self.force_input_channel:
            volts += self.analog_input(self._advance(self.axes[AXIS], now).position_um)
        return 100.0 * volts / self.input_range_v if normalised else volts

    @staticmethod
    def _num(v: float) -> str:
        return f"{v:.7f}"

    @staticmethod
    def _answer(items: list[tuple[str, str]]) -> str:
        return " \n".join(f"{k}={v}" for k, v in items) + "\n"

    @staticmethod
    def _float(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise _Fail(1) from None
        if not math.isfinite(v):
            raise _Fail(1)
        return v

    def _pairs(self, args: list[str]) -> list[tuple[str, str]]:
        if not args or len(args) % 2:
            raise _Fail(1)
        pairs = list(zip(args[::2], args[1::2]))
        self._axes([a for a, _ in pairs])
        return pairs

    def _axes(self, args: list[str]) -> list[str]:
        axes = args or list(self.model.axes)
        if any(a not in self.axes for a in axes):
            raise _Fail(15)
        return axes

    def _channels(self, args: list[str]) -> list[int]:
        if not args:
            return list(range(1, self.channels + 1))
        try:
            chans = [int(a) for a in args]
        except ValueError:
            raise _Fail(1) from None
        if any(not 1 <= c <= self.channels for c in chans):
            raise _Fail(23)
        return chans


class _SerialWire:
    """The controller's end of an RS-232 line on a pseudo-terminal: what crosses it takes 10 bits a byte."""

    def __init__(self, fd: int, baudrate: int, quit_: threading.Event) -> None:
        self.fd, self.byte_s, self._quit = fd, 10.0 / baudrate, quit_

    def recv(self, n: int) -> bytes:
        import os
        import select

        ready, _, _ = select.select([self.fd], [], [], 0.1)
        if not ready:
            raise TimeoutError
        data = os.read(self.fd, n)
        self._quit.wait(len(data) * self.byte_s)  # the query's bytes arrive one after the other
        return data

    def sendall(self, data: bytes) -> None:
        import os

        self._quit.wait(len(data) * self.byte_s)  # the answer's last byte arrives this much later
        os.write(self.fd, data)

    def shutdown(self, how: int) -> None:
        pass

    def close(self) -> None:
        pass


_GARBLE = str.maketrans("0123456789", "OlZEhSbTBq")


class _Fail(Exception):
    def __init__(self, code: int) -> None:
        self.code = code


def main() -> None:
    """Serve a simulated controller for a bounded time: `python tests/gcs_simulator.py --seconds 60`."""
    import argparse

    p = argparse.ArgumentParser(description="GCS 2 controller simulator on 127.0.0.1")
    p.add_argument("--seconds", type=float, default=60.0, help="serve this long, then stop (default 60)")
    p.add_argument("--model", choices=sorted(MODELS), default="E-709", help="controller model and channel layout")
    p.add_argument("--reply-delay-s", type=float, default=0.0, help="delay every answer by this much [s]")
    p.add_argument("--servo-hz", type=float, default=0.0, help="closed-loop natural frequency [Hz] (0: reach targets at once)")
    p.add_argument("--noise-um", type=float, default=0.0, help="position sensor noise, standard deviation [µm]")
    args = p.parse_args()
    with GcsSimulator(
        model=args.model,
        analog_input=lambda x_um: 0.05 + 0.1 * max(x_um - 10.0, 0.0),
        servo=ServoDynamics(args.servo_hz) if args.servo_hz > 0 else None,
        position_noise_um=args.noise_um,
    ) as sim:
        sim.reply_delay_s = args.reply_delay_s
        print(sim.port, flush=True)
        time.sleep(args.seconds)


if __name__ == "__main__":
    main()


def calibration(rig_name: str) -> Calibration:
    """A calibration record for a GCS rig under test: K_c 5 N/m, 2 µN/V at 0.05 V offset, 0–80 µm travel."""
    return Calibration(rig_name=rig_name, calibrated_on=datetime.date(2026, 3, 1), kc_n_per_m=5.0,
                       kc_method="thermal tune", force_sensitivity_n_per_v=2e-6, force_offset_v=0.05,
                       travel_min_m=0.0, travel_max_m=80e-6)
