"""Error answers of the API: the `Message` body, the `responses=` declarations, and the handlers that
turn domain errors, validation errors and HTTP errors into `{"detail": ...}` answers."""

from __future__ import annotations

import math
from typing import Any

from fastapi import Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import DomainError, Unprocessable

DB_ID_MAX = 2**31 - 1
"""Largest id a client may name: ids are 32-bit integers on PostgreSQL (SQLite takes 64 bits)."""


class Message(BaseModel):
    """An error a person can act on."""

    detail: str


_DESCRIPTIONS = {
    400: "the body could not be read",
    404: "the resource does not exist",
    409: "the request conflicts with the present state (rig busy, name taken, run not running)",
    413: "request body larger than the limit",
    500: "the stored data of the run cannot be read back (the message names the run and the chunk)",
}


def responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """`responses=` entries for error answers with a `Message` body."""
    return {code: {"model": Message, "description": _DESCRIPTIONS.get(code, "error")} for code in codes}


def _safe(value: Any) -> Any:
    """JSON-safe copy: non-finite floats as strings, lone surrogates escaped (clients send both)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, str):
        return value.encode("utf-8", "backslashreplace").decode("utf-8")
    if isinstance(value, dict):
        return {_safe(k): _safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_safe(v) for v in value]
    return value


INPUT_DEPTH = 8
"""How deep the `input` echoed in a 422 goes; deeper parts become "…" (a deeply nested input would exhaust the
recursion limit of the encoders, and nobody reads an echo that deep)."""


def _clip(value: Any, depth: int = 0) -> Any:
    """`value` with its arrays and objects cut off below INPUT_DEPTH levels."""
    if isinstance(value, dict):
        return "…" if depth >= INPUT_DEPTH else {k: _clip(v, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return "…" if depth >= INPUT_DEPTH else [_clip(v, depth + 1) for v in value]
    return value


async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    """422 with pydantic's field errors, renderable whatever the client sent (NaN, inf, lone surrogates, deep nesting)."""
    errors = []
    for e in exc.errors():
        e = dict(e)
        if "input" in e:
            e["input"] = _clip(e["input"])
        ctx = e.get("ctx")
        if isinstance(ctx, dict) and isinstance(ctx.get("error"), BaseException):
            e["ctx"] = {**ctx, "error": str(ctx["error"])}
        if e.get("type") in ("float_type", "int_type") and isinstance(e.get("input"), bool):
            # Numbers and ids are strict: true is not 1 (a `"sample_id": true` would otherwise name sample 1).
            e["msg"] = f"{e['msg']}, not a boolean (true and false are not numbers here)"
        errors.append(e)
    return JSONResponse({"detail": _safe(jsonable_encoder(errors))}, status.HTTP_422_UNPROCESSABLE_CONTENT)


def _unparsable_body(cause: BaseException | None) -> str:
    """Why FastAPI could not parse a JSON body, in words a client can act on (FastAPI chains the parser's error)."""
    if isinstance(cause, RecursionError):
        return ("the request body could not be parsed: its JSON is nested too deeply (arrays or objects within each "
                "other); no request of this API nests more than a few levels")
    if isinstance(cause, ValueError) and "digits" in str(cause):
        return "the request body could not be parsed: its JSON has a number of more than 4300 digits"
    return "the request body could not be parsed: send UTF-8 JSON with Content-Type application/json"


async def http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
    """HTTP errors as `{"detail": ...}`, with a clearer word for bodies FastAPI could not parse."""
    detail: Any = exc.detail
    if exc.status_code == 400 and detail == "There was an error parsing the body":
        detail = _unparsable_body(exc.__cause__)
    return JSONResponse({"detail": _safe(detail)}, exc.status_code, headers=getattr(exc, "headers", None))


async def domain_error(_: Request, exc: DomainError) -> JSONResponse:
    """A domain error as its status: a message (404, 409), or field errors shaped like pydantic's (422)."""
    if isinstance(exc, Unprocessable):
        body: Any = [{"loc": list(exc.loc), "msg": exc.message, "type": "value_error"}]
    else:
        body = str(exc)
    return JSONResponse({"detail": _safe(body)}, exc.status_code)
