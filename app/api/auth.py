"""Access control: the API token, browser origins and the request body limit, as ASGI middleware.

Rules (documented in docs/api.md, "Access and bad input"):

- Every HTTP request and websocket must name the console in its `Host` header: a loopback name
  (127.0.0.1, localhost, [::1]) or the configured host on the console's port, or an entry of
  `FIBRIL_ALLOWED_HOSTS`. Others get 400, a websocket's handshake too (where the server cannot
  answer a handshake with HTTP, it is accepted and closed with 1008 and a reason), so a page whose
  own name was made to resolve to this machine (DNS rebinding) reaches nothing.
- With `FIBRIL_API_TOKEN` set, every mutating request (POST, PUT, PATCH, DELETE) and every
  websocket must carry it: `Authorization: Bearer <token>`, or for websockets (browsers cannot
  set headers on them) the query `?token=<token>`. HTTP requests without it get 401 with
  `WWW-Authenticate: Bearer`; websockets are accepted and closed at once with code 1008 and a
  reason, so a browser sees why. Tokens are compared in constant time.
- GET/HEAD of `/api/*` need the token only when `reads_need_token` (by default when the console
  is bound off loopback); `/api/health`, the dashboard's static files and the OpenAPI document
  stay open so a browser can load the page and ask for the token.
- A request a browser sends from another origin (an `Origin` header that is neither http(s) on
  an allowed host nor in `FIBRIL_ALLOWED_ORIGINS`; never compared with the request's own Host)
  is refused with 403 when it mutates or opens a websocket, token or not: a web page on the
  operator's machine cannot press e-stop or start a run behind their back. There is no wildcard
  CORS.
- Request bodies larger than `max_body_bytes` get 413 before they are read in full.
"""

from __future__ import annotations

import hmac
import logging
import re
from typing import Any
from urllib.parse import parse_qsl

import orjson
from fastapi import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ..settings import Settings, host_name, split_host

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
OPEN_PATHS = frozenset({"/api/health"})
WS_POLICY_VIOLATION = 1008


def _header(scope: Scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", ()):
        if k == name:
            return str(v.decode("latin-1"))
    return None


def bearer_token(scope: Scope) -> str | None:
    """The token of an `Authorization: Bearer …` header, if any."""
    value = _header(scope, b"authorization")
    if value is None:
        return None
    scheme, _, token = value.strip().partition(" ")
    return token.strip() if scheme.lower() == "bearer" and token.strip() else None


def query_token(scope: Scope) -> str | None:
    """The `token` query parameter (websockets only)."""
    for k, v in parse_qsl(scope.get("query_string", b"").decode("latin-1")):
        if k == "token":
            return v
    return None


def token_matches(given: str | None, expected: str) -> bool:
    """Constant-time comparison of a presented token with the configured one."""
    if given is None:
        return False
    return hmac.compare_digest(given.encode("utf-8", "surrogateescape"), expected.encode("utf-8"))


LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


class HostPolicy:
    """Which `Host` headers and browser `Origin`s the console answers (DNS rebinding, cross-site requests).

    A Host is allowed when it is a loopback name (127.0.0.1, localhost, [::1]) or the configured host on the
    console's port, or an entry of FIBRIL_ALLOWED_HOSTS (`name`: any port; `name:port`: that port). A Host without
    a port means the scheme's default one. The console's port is the configured one, or with port 0 the port the
    request came in on. An Origin is allowed when it is in FIBRIL_ALLOWED_ORIGINS, or is http(s) on an allowed host.
    """

    def __init__(self, settings: Settings) -> None:
        self.port = settings.port
        on_port = set(LOOPBACK_NAMES)
        if settings.host not in ("", "0.0.0.0", "::"):
            on_port.add(host_name(settings.host))
        self.on_port = frozenset(on_port)
        any_port: set[str] = set()
        exact: set[tuple[str, int]] = set()
        for entry in settings.allowed_hosts:
            parsed = split_host(entry)
            assert parsed is not None, entry  # the settings validated it
            name, port = parsed
            if port is None:
                any_port.add(name)
            else:
                exact.add((name, port))
        self.any_port, self.exact = frozenset(any_port), frozenset(exact)
        self.origins = frozenset(o.rstrip("/").lower() for o in settings.allowed_origins)

    def console_port(self, scope: Scope) -> int | None:
        if self.port:
            return self.port
        server = scope.get("server")
        return int(server[1]) if server and server[1] is not None else None

    def _allowed(self, name: str, port: int | None, scope: Scope) -> bool:
        if name in self.any_port or (name, port) in self.exact:
            return True
        return name in self.on_port and port is not None and port == self.console_port(scope)

    def host_allowed(self, scope: Scope) -> bool:
        """True if the request's Host header names this console (a request without one is let through: browsers
        always send it, and only a browser can be made to send a request behind the operator's back)."""
        host = _header(scope, b"host")
        if host is None:
            return True
        parsed = split_host(host)
        if parsed is None:
            return False
        name, port = parsed
        return self._allowed(name, port if port is not None else DEFAULT_PORTS.get(scope.get("scheme", "http")), scope)

    def origin_allowed(self, origin: str, scope: Scope) -> bool:
        """True if a browser `Origin` is an allowed host's (http or https) or in FIBRIL_ALLOWED_ORIGINS."""
        origin = origin.strip().rstrip("/").lower()
        if origin in self.origins:
            return True
        scheme, sep, rest = origin.partition("://")
        if not sep or scheme not in ("http", "https"):
            return False
        parsed = split_host(rest)
        if parsed is None:
            return False
        name, port = parsed
        return self._allowed(name, port if port is not None else DEFAULT_PORTS[scheme], scope)

    def describe(self, scope: Scope) -> str:
        """The names this console answers to, for a refusal."""
        port = self.console_port(scope)
        names = [f"{n}:{port}" for n in sorted(self.on_port)] + sorted(self.any_port)
        names += [f"{n}:{p}" for n, p in sorted(self.exact)]
        return ", ".join(names)


async def _json(send: Send, status: int, detail: str, headers: list[tuple[bytes, bytes]] | None = None) -> None:
    body = orjson.dumps({"detail": detail})
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *(headers or [])]})
    await send({"type": "http.response.body", "body": body})


async def _refuse_websocket(receive: Receive, send: Send, reason: str) -> None:
    # Accept, then close with 1008: a browser sees the code and the reason (a refused handshake shows as 1006 only).
    msg = await receive()
    if msg["type"] != "websocket.connect":
        return
    await send({"type": "websocket.accept"})
    await send({"type": "websocket.close", "code": WS_POLICY_VIOLATION, "reason": reason[:120]})


async def _deny_websocket(receive: Receive, send: Send, status: int, detail: str) -> None:
    # Refuse the handshake itself with an HTTP answer (the ASGI websocket denial response): the socket never opens.
    msg = await receive()
    if msg["type"] != "websocket.connect":
        return
    body = orjson.dumps({"detail": detail})
    await send({"type": "websocket.http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "websocket.http.response.body", "body": body})


class AccessMiddleware:
    """Token and origin checks for every HTTP request and websocket (see the module docstring)."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.token = settings.api_token
        self.reads_need_token = settings.reads_need_token
        self.hosts = HostPolicy(settings)

    def _host_refusal(self, scope: Scope) -> str:
        host = _header(scope, b"host")
        return (f"Host {host!r} is not a name this console answers to ({self.hosts.describe(scope)}); a page that "
                "reached the console through another name (DNS rebinding) is refused. If the name is this "
                "console's, add it to FIBRIL_ALLOWED_HOSTS")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind in ("http", "websocket") and not self.hosts.host_allowed(scope):
            if kind == "http":
                await _json(send, 400, self._host_refusal(scope))
            elif "websocket.http.response" in scope.get("extensions", {}):
                await _deny_websocket(receive, send, 400, self._host_refusal(scope))
            else:
                host = _header(scope, b"host")
                await _refuse_websocket(receive, send, f"Host {host!r} is not allowed; add it to FIBRIL_ALLOWED_HOSTS")
            return
        if kind == "websocket":
            origin = _header(scope, b"origin")
            if origin is not None and not self.hosts.origin_allowed(origin, scope):
                await _refuse_websocket(receive, send, f"origin {origin} is not allowed; add it to FIBRIL_ALLOWED_ORIGINS")
                return
            if self.token is not None and not token_matches(bearer_token(scope) or query_token(scope), self.token):
                await _refuse_websocket(receive, send, "API token missing or wrong: connect with ?token=<token> "
                                                       "or an Authorization: Bearer header")
                return
        elif kind == "http":
            method = scope["method"].upper()
            path = scope["path"]
            mutating = method in MUTATING
            if mutating:
                origin = _header(scope, b"origin")
                if origin is not None and not self.hosts.origin_allowed(origin, scope):
                    await _json(send, 403, f"cross-origin {method} from {origin} refused; the console answers its own "
                                           "pages (the allowed hosts) and the origins in FIBRIL_ALLOWED_ORIGINS")
                    return
            needs = self.token is not None and path not in OPEN_PATHS and (
                mutating or (self.reads_need_token and path.startswith("/api/")))
            if needs:
                given = bearer_token(scope)
                if not token_matches(given, self.token):  # type: ignore[arg-type]
                    what = "writes" if mutating else "reads"
                    if given is None:
                        detail = (f"this console needs its API token for {what} ({method} {path}): send the header "
                                  "'Authorization: Bearer <token>' with the token set in FIBRIL_API_TOKEN")
                        challenge = b'Bearer realm="fibril"'
                    else:
                        detail = "the API token is wrong; use the token set in FIBRIL_API_TOKEN on the console"
                        challenge = b'Bearer realm="fibril", error="invalid_token"'
                    await _json(send, 401, detail, [(b"www-authenticate", challenge)])
                    return
        await self.app(scope, receive, send)


class BodyTooLarge(HTTPException):
    """A request body above the limit (413)."""


class BodyLimitMiddleware:
    """Answer 413 to request bodies above `max_bytes`, by Content-Length or while they stream in."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    def _error(self) -> BodyTooLarge:
        return BodyTooLarge(413, f"request body too large: the console takes at most {self.max_bytes} bytes "
                                 f"({self.max_bytes / 1048576:g} MiB)")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = _header(scope, b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            await _json(send, 413, str(self._error().detail))
            return
        total = 0
        started = False

        async def limited() -> Message:
            nonlocal total
            msg = await receive()
            if msg["type"] == "http.request":
                total += len(msg.get("body", b""))
                if total > self.max_bytes:
                    raise self._error()
            return msg

        async def tracked(msg: Message) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, limited, tracked)
        except BodyTooLarge as exc:
            if started:
                raise
            await _json(send, 413, str(exc.detail))


_TOKEN_IN_URL = re.compile(r"([?&]token=)[^&\s\"]+")


class RedactTokens(logging.Filter):
    """Hide `?token=…` in log lines (uvicorn logs websocket paths with their query)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = tuple(_TOKEN_IN_URL.sub(r"\1***", a) if isinstance(a, str) else a
                                for a in (record.args if isinstance(record.args, tuple) else (record.args,)))
        if isinstance(record.msg, str) and "token=" in record.msg:
            record.msg = _TOKEN_IN_URL.sub(r"\1***", record.msg)
        return True


def install_log_redaction() -> None:
    """Attach the token filter to uvicorn's loggers (idempotent)."""
    for name in ("uvicorn.error", "uvicorn.access"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())


_MESSAGE_REF = {"$ref": "#/components/schemas/Message"}


def document_access(schema: dict[str, Any], settings: Settings) -> dict[str, Any]:
    """Add the bearer scheme and the 401/403/413 answers of the middleware to an OpenAPI document."""
    components = schema.setdefault("components", {})
    components.setdefault("securitySchemes", {})["bearer"] = {
        "type": "http", "scheme": "bearer",
        "description": "FIBRIL_API_TOKEN; needed when the console has one set",
    }
    components.setdefault("schemas", {}).setdefault("Message", {
        "title": "Message", "type": "object", "required": ["detail"],
        "properties": {"detail": {"title": "Detail", "type": "string"}},
    })

    def answer(description: str) -> dict[str, Any]:
        return {"description": description, "content": {"application/json": {"schema": _MESSAGE_REF}}}

    for path, ops in schema.get("paths", {}).items():
        for method, op in ops.items():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            mutating = method.upper() in MUTATING
            if path in OPEN_PATHS or not (mutating or settings.reads_need_token):
                continue
            op["security"] = [{"bearer": []}, {}] if settings.api_token is None else [{"bearer": []}]
            op["responses"].setdefault("401", answer("API token missing or wrong (when one is set)"))
            if mutating:
                op["responses"].setdefault("403", answer("request from a browser origin that is not allowed"))
                op["responses"].setdefault("413", answer("request body larger than the limit"))
    return schema

