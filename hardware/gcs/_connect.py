"""Open a pipython `GCSDevice` over the interface the settings name."""

from __future__ import annotations

import select
import socket
from typing import Any

from .settings import GcsSettings


def _socket_class() -> type:
    from pipython.pidevice.interfaces.pisocket import PISocket

    class _Socket(PISocket):  # type: ignore[misc]  # pipython ships no type information
        """PISocket with a bounded connect, reads that wait in select() and report a closed connection, and a close
        that is safe to call twice.

        PISocket's read() returns '' both when nothing has arrived and when the controller has closed the connection
        (so a lost controller looks like a slow one until the timeout, and its flush() never ends); here a closed
        connection raises ConnectionError.
        """

        def __init__(self, host: str, port: int, connect_timeout_s: float) -> None:
            self._connect_timeout_s = connect_timeout_s
            super().__init__(host, port, autoconnect=True)

        def ConnectTCPIP(self, ipaddress: str, ipport: int = 50000) -> None:  # noqa: N802 (pipython's name)
            # PISocket connects without a timeout; an unreachable controller would hang for minutes.
            self._host, self._port = ipaddress, ipport
            self._socket = socket.create_connection((ipaddress, ipport), timeout=self._connect_timeout_s)
            self._socket.setblocking(False)
            self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._connected = True
            self.flush()
            self.call_connection_status_changed_callback(self)

        def read(self) -> str:
            try:
                ready, _, _ = select.select([self._socket], [], [], _POLL_S)
            except (ValueError, OSError) as exc:  # closed socket: no file descriptor any more
                raise ConnectionError(f"the connection to {self._host}:{self._port} is closed") from exc
            if not ready:
                return ""
            try:
                received = self._socket.recv(2048)
            except BlockingIOError:
                return ""
            if not received:
                raise ConnectionError(f"the controller at {self._host}:{self._port} closed the connection")
            return str(received.decode(encoding="cp1252", errors="ignore"))

        def flush(self) -> None:
            while True:
                try:
                    received = self._socket.recv(2048)
                except BlockingIOError:
                    return
                if not received:
                    raise ConnectionError(f"the controller at {self._host}:{self._port} closed the connection")

        def close(self) -> None:
            if not self._connected:
                return
            self._connected = False
            try:
                self._socket.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass  # the controller closed first
            self._socket.close()
            self.call_connection_status_changed_callback(self)

    return _Socket


_POLL_S = 1e-3
"""longest wait in one read() for bytes to arrive [s]; select() returns as soon as they do."""


def interface(dev: Any) -> Any:
    """The pipython gateway under a GCSDevice (send(str), read() -> str without waiting for a whole answer)."""
    return dev.gcsdevice.messages.interface


def connect(settings: GcsSettings) -> Any:
    """A connected pipython GCSDevice (pipython is imported here, so it stays an optional extra)."""
    from pipython import GCSDevice

    s = settings
    if s.use_gcs_library:
        dev = GCSDevice()
        if s.interface == "tcp":
            dev.ConnectTCPIP(s.host, s.port)
        elif s.interface == "serial":
            dev.ConnectRS232(s.serial_port, s.baudrate)
        else:
            dev.ConnectUSB(s.usb_serial_number)
        return dev
    if s.interface == "tcp":
        gateway = _socket_class()(s.host, s.port, s.timeout_s)
        return GCSDevice(gateway=gateway)
    if s.interface == "serial":
        from pipython.pidevice.interfaces.piserial import PISerial

        return GCSDevice(gateway=PISerial(s.serial_port, s.baudrate))
    from pipython.pidevice.interfaces.piusb import PIUSB

    dev = GCSDevice(gateway=PIUSB())
    dev.ConnectUSB(s.usb_serial_number, pid=s.usb_product_id)
    return dev


def disconnect(dev: Any) -> None:
    """Release a GCSDevice (unregister pipython's callback, close the interface); a dead link never stops it."""
    try:
        dev.__exit__(None, None, None)
    except Exception:  # noqa: BLE001 - a dead link must not stop the release
        pass
