"""A small PI GCS 2 controller on a real TCP socket (127.0.0.1, free port), for the GCS backend's tests.

It behaves like a single-axis E-709 with an analog input, as the GCS 2 command reference
describes: one command per LF-terminated line; commands without `?` give no answer; a query's
answer is `item=value`, with the lines of a multi-item answer joined by " \\n" (space before LF)
and the last ending in a bare LF; the controller stores only the last error, which `ERR?` reports
and resets to 0; a command or query that fails sets the error and sends nothing. `MOV` with the
servo off sets error 5, outside TMN/TMX error 7 (no axis moves then); an unknown axis error 15,
an unknown channel error 23, bad arguments error 1, an unknown command error 2, `HLT`/`STP`
error 10; switching the servo on sets the target to the present position.

Input signal channel 1 is the piezo sensor (position in µm); channels 2.. are analog inputs whose
value (TSP?, scaled to volts) comes from `analog_input(position_um)`. Test helper only.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

AXIS = "1"
ANALOG_TARGET_PARAM = 0x06000500


class GcsSimulator:
    """E-709-like controller: one axis, `channels` input signal channels, servo, travel limits."""

    def __init__(
        self,
        tmn_um: float = 0.0,
        tmx_um: float = 100.0,
        channels: int = 2,
        position_um: float = 10.0,
        analog_input: Callable[[float], float] | None = None,
        analog_target_channel: int = 0,
        csv: str = "2.0",
        idn: str = "(c)2024 Physik Instrumente (PI) GmbH & Co. KG, E-709.CRG, 0123456789, 01.240",
    ) -> None:
        self.tmn_um = tmn_um
        self.tmx_um = tmx_um
        self.channels = channels
        self.position_um = position_um
        self.target_um = position_um
        self.servo = False
        self.error = 0
        self.analog_input = analog_input or (lambda _x: 0.0)
        self.analog_target_channel = analog_target_channel
        self.input_range_v = 10.0
        self.csv = csv
        self.idn = idn
        self.reply_delay_s = 0.0
        self.received: list[str] = []
        self.moves_um: list[float] = []
        self.lock = threading.Lock()
        self._server: socket.socket | None = None
        self._clients: list[socket.socket] = []
        self._threads: list[threading.Thread] = []
        self._quit = threading.Event()
        self.port = 0

    # -- server ---------------------------------------------------------------------------
    def start(self) -> int:
        """Listen on 127.0.0.1 at a free port; returns the port."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)
        srv.settimeout(0.1)
        self._server = srv
        self.port = srv.getsockname()[1]
        t = threading.Thread(target=self._accept, name="gcs-sim-accept", daemon=True)
        t.start()
        self._threads.append(t)
        return self.port

    def stop(self) -> None:
        """Close the listener and every client; join the threads (bounded)."""
        self._quit.set()
        self.drop_clients()
        if self._server is not None:
            self._server.close()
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
                answer = self.handle(line.decode("cp1252").strip())
                if answer is not None:
                    if self.reply_delay_s:
                        time.sleep(self.reply_delay_s)
                    try:
                        conn.sendall(answer.encode("cp1252"))
                    except OSError:
                        return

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
        if cmd == "*IDN?":
            return self.idn + "\n"
        if cmd == "CSV?":
            return self.csv + "\n"
        if cmd == "ERR?":
            code, self.error = self.error, 0
            return f"{code}\n"
        if cmd == "SAI?":
            if args not in ([], ["ALL"]):
                raise _Fail(1)
            return AXIS + "\n"
        if cmd == "TSC?":
            return f"{self.channels}\n"
        if cmd == "SVO":
            pairs = self._pairs(args)
            for _, v in pairs:
                if v not in ("0", "1"):
                    raise _Fail(1)
            on = pairs[-1][1] == "1"
            if on and not self.servo:
                self.target_um = self.position_um
            self.servo = on
            return None
        if cmd == "MOV":
            pairs = self._pairs(args)
            values = [self._float(v) for _, v in pairs]
            if not self.servo:
                raise _Fail(5)
            if any(not (self.tmn_um <= v <= self.tmx_um) for v in values):
                raise _Fail(7)
            self.target_um = self.position_um = values[-1]
            self.moves_um.append(values[-1])
            return None
        if cmd in ("HLT", "STP"):
            if cmd == "HLT":
                self._axes(args)
            self.target_um = self.position_um
            self.error = 10
            return None
        axis_queries: dict[str, Callable[[], str]] = {
            "POS?": lambda: self._num(self.position_um),
            "MOV?": lambda: self._num(self.target_um),
            "TMN?": lambda: self._num(self.tmn_um),
            "TMX?": lambda: self._num(self.tmx_um),
            "SVO?": lambda: "1" if self.servo else "0",
            "ONT?": lambda: "1",
        }
        if cmd in axis_queries:
            axes = self._axes(args)
            return self._answer([(a, axis_queries[cmd]()) for a in axes])
        if cmd in ("TSP?", "TNS?"):
            chans = self._channels(args)
            return self._answer([(str(c), self._num(self._input(c, normalised=cmd == "TNS?"))) for c in chans])
        if cmd == "SPA?":
            if len(args) != 2:
                raise _Fail(1)
            self._axes(args[:1])
            if int(args[1], 0) != ANALOG_TARGET_PARAM:
                raise _Fail(54)
            return f"{AXIS} 0x{ANALOG_TARGET_PARAM:08X}={self.analog_target_channel}\n"
        raise _Fail(2)

    def _input(self, channel: int, normalised: bool) -> float:
        if channel == 1:
            return 100.0 * self.position_um / self.tmx_um if normalised else self.position_um
        volts = self.analog_input(self.position_um)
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

    @staticmethod
    def _axes(args: list[str]) -> list[str]:
        axes = args or [AXIS]
        if any(a != AXIS for a in axes):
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


class _Fail(Exception):
    def __init__(self, code: int) -> None:
        self.code = code


def main() -> None:
    """Serve a simulated controller for a bounded time: `python tests/gcs_simulator.py --seconds 60`."""
    import argparse

    p = argparse.ArgumentParser(description="GCS 2 controller simulator on 127.0.0.1")
    p.add_argument("--seconds", type=float, default=60.0, help="serve this long, then stop (default 60)")
    p.add_argument("--reply-delay-s", type=float, default=0.0, help="delay every answer by this much [s]")
    args = p.parse_args()
    with GcsSimulator(analog_input=lambda x_um: 0.05 + 0.1 * max(x_um - 10.0, 0.0)) as sim:
        sim.reply_delay_s = args.reply_delay_s
        print(sim.port, flush=True)
        time.sleep(args.seconds)


if __name__ == "__main__":
    main()
