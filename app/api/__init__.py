"""The HTTP + websocket API: `create_app(settings)` builds the FastAPI app around a Console."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..console import Console
from ..errors import DomainError
from ..settings import Settings
from . import calibrations, live, protocols, queue, results, rig, runs, samples
from .auth import AccessMiddleware, BodyLimitMiddleware, document_access, install_log_redaction
from .problems import domain_error, http_error, validation_error

STATIC_DIR = Path(__file__).resolve().parents[2] / "static"


def create_app(settings: Settings, console: Console | None = None) -> FastAPI:
    """The console's app; the lifespan starts and stops the console behind it."""
    console = console or Console(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        install_log_redaction()
        console.start()
        await console.hub.start()
        try:
            yield
        finally:
            await console.hub.stop()
            console.stop()

    app = FastAPI(title="Fibril console", version="0.1.0", lifespan=lifespan,
                  description="Force-controlled tensile tests of single fibrils. Display units are in field names.")
    app.state.console = console
    app.state.settings = settings
    # The last middleware added runs first: access (token, origin), then the body limit, then CORS (explicit list only).
    if settings.allowed_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.allowed_origins, allow_credentials=False,
                           allow_methods=["GET", "POST", "PUT", "PATCH", "DELETE"],
                           allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(AccessMiddleware, settings=settings)
    app.add_exception_handler(RequestValidationError, validation_error)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, http_error)  # type: ignore[arg-type]

    app.add_exception_handler(DomainError, domain_error)  # type: ignore[arg-type]

    for r in (samples.router, protocols.router, runs.router, queue.router, calibrations.router, results.router, rig.router, live.router):
        app.include_router(r)
    if STATIC_DIR.is_dir():
        app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="static")

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = document_access(FastAPI.openapi(app), settings)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app
