"""uvicorn as `fibril serve` runs it: the h11 protocol with a deadline for every request, and the server's limits.

uvicorn closes a keep-alive connection left idle after a response (`timeout_keep_alive`), but nothing
else: a connection that sends nothing, or half a request's headers, or its headers a byte at a time
(slowloris), or a body that never ends, would stay open for good. `TimedH11Protocol` gives each request
`http_request_timeout_s` from the moment the connection opens, or its previous response ends, to arrive in
full; past that the connection is closed (with a 408 when nothing of a response is in flight). Once a
request is in, the deadline is off while it is answered, however long that takes, and a websocket
upgrade leaves it behind with the HTTP protocol.
"""

from __future__ import annotations

import asyncio
from typing import Any

import h11
from uvicorn.config import Config
from uvicorn.protocols.http.h11_impl import H11Protocol

from ..settings import Settings

_TIMEOUT_BODY = b'{"detail":"the request did not arrive in full in time; the connection is closed"}'
_TIMEOUT_RESPONSE = (b"HTTP/1.1 408 Request Timeout\r\ncontent-type: application/json\r\nconnection: close\r\n"
                     b"content-length: " + str(len(_TIMEOUT_BODY)).encode() + b"\r\n\r\n" + _TIMEOUT_BODY)
_WAITING = (h11.IDLE, h11.SEND_BODY)
"""The client's states in which its request has not arrived in full."""


class TimedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol, closing a connection whose request does not arrive in full within `request_timeout_s`."""

    request_timeout_s = 10.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._request_deadline: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._disarm_if_in()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm()  # the next request has its own deadline (a pipelined one already read is disarmed below)
            self._disarm_if_in()

    def _arm(self) -> None:
        self._disarm()
        self._request_deadline = self.loop.call_later(self.request_timeout_s, self._timed_out)

    def _disarm(self) -> None:
        if self._request_deadline is not None:
            self._request_deadline.cancel()
            self._request_deadline = None

    def _disarm_if_in(self) -> None:
        if self.transport.get_protocol() is not self or self.conn.their_state not in _WAITING:
            self._disarm()

    def _timed_out(self) -> None:
        self._request_deadline = None
        if self.transport.is_closing() or self.transport.get_protocol() is not self:
            return
        if self.conn.their_state not in _WAITING:
            return
        if self.cycle is None or self.cycle.response_complete:
            self.transport.write(_TIMEOUT_RESPONSE)
        self.logger.info("closed a connection whose request did not arrive in full within %g s", self.request_timeout_s)
        self.transport.close()


def server_config(app: Any, settings: Settings, port: int) -> Config:
    """The uvicorn configuration of the console (`fibril serve`)."""
    protocol = type("TimedH11Protocol", (TimedH11Protocol,), {"request_timeout_s": settings.http_request_timeout_s})
    return Config(app, host=settings.host, port=port, log_level="info", http=protocol, ws="websockets-sansio",
                  ws_per_message_deflate=False, timeout_graceful_shutdown=3,
                  timeout_keep_alive=settings.http_keep_alive_s,
                  h11_max_incomplete_event_size=settings.http_max_header_bytes)
