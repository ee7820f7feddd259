"""Open a pipython `GCSDevice` over the interface the settings name."""

from __future__ import annotations

import socket
from typing import Any

from .settings import GcsSettings


def _socket_class() -> type:
    from pipython.pidevice.interfaces.pisocket import PISocket

    class _Socket(PISocket):  # type: ignore[misc]  # pipython ships no type information
        """PISocket with a bounded connect and a close that is safe to call twice."""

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
