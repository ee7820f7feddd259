"""Access control: the API token, browser origins and the request body limit, as ASGI middleware.

Rules (documented in docs/api.md, "Access and bad input"):

- With `FIBRIL_API_TOKEN` set, every mutating request (POST, PUT, PATCH, DELETE) and every
  websocket must carry it: `Authorization: Bearer <token>`, or for websockets (browsers cannot
  set headers on them) the query `?token=<token>`. HTTP requests without it get 401 with
  `WWW-Authenticate: Bearer`; websockets are accepted and closed at once with code 1008 and a
  reason, so a browser sees why. Tokens are compared in constant time.
- GET/HEAD of `/api/*` need the token only when `reads_need_token` (by default when the console
  is bound off loopback); `/api/health`, the dashboard's static files and the OpenAPI document
  stay open so a browser can load the page and ask for the token.
- A request a browser sends from another origin (an `Origin` header that is neither the
  console's own host nor in `FIBRIL_ALLOWED_ORIGINS`) is refused with 403 when it mutates or
  opens a websocket, token or not: a web page on the operator's machine cannot press e-stop or
  start a run behind their back. There is no wildcard CORS.
- Request bodies larger than `max_body_bytes` get 413 before they are read in full.
"""

from __future__ import annotations

import hmac
import logging
import re
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import orjson
from fastapi import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ..settings import Settings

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


def same_origin(scope: Scope, origin: str, allowed: frozenset[str]) -> bool:
    """True if a browser `Origin` is the console's own (its Host header) or explicitly allowed."""
    if origin.rstrip("/") in allowed:
        return True
    host = _header(scope, b"host")
    parts = urlsplit(origin)
    return bool(host) and parts.scheme in ("http", "https") and parts.netloc.lower() == host.lower()  # type: ignore[union-attr]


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


class AccessMiddleware:
    """Token and origin checks for every HTTP request and websocket (see the module docstring)."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.token = settings.api_token
        self.reads_need_token = settings.reads_need_token
        self.allowed = frozenset(o.rstrip("/") for o in settings.allowed_origins)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind == "websocket":
            origin = _header(scope, b"origin")
            if origin is not None and not same_origin(scope, origin, self.allowed):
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
                if origin is not None and not same_origin(scope, origin, self.allowed):
                    await _json(send, 403, f"cross-origin {method} from {origin} refused; the console answers its own "
                                           "pages and the origins in FIBRIL_ALLOWED_ORIGINS")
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

