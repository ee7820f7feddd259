"""`fibril serve` and `fibril db upgrade`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import ValidationError

if TYPE_CHECKING:
    from ..settings import Settings


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("serve", help="run the console (HTTP, websocket, control loop) on the configured rig")
    p.add_argument("--host", help="bind address (default 127.0.0.1; FIBRIL_HOST)")
    p.add_argument("--port", type=int, help="HTTP port (default 8000; FIBRIL_PORT)")
    p.add_argument("--data-dir", type=Path, help="data directory (FIBRIL_DATA_DIR)")
    p.set_defaults(func=serve)
    db = sub.add_parser("db", help="database maintenance")
    dbsub = db.add_subparsers(dest="db_command", required=True)
    up = dbsub.add_parser("upgrade", help="migrate the database to the newest schema")
    up.add_argument("--data-dir", type=Path)
    up.set_defaults(func=db_upgrade)


def _settings(args: argparse.Namespace) -> Settings:
    from ..settings import Settings, SettingsError

    overrides = {k: v for k, v in {"host": getattr(args, "host", None), "port": getattr(args, "port", None),
                                    "data_dir": getattr(args, "data_dir", None)}.items() if v is not None}
    try:
        return Settings(**overrides)
    except (ValidationError, SettingsError) as exc:
        msg = str(exc)
        if isinstance(exc, ValidationError):
            msg = "; ".join(_setting_name(e["loc"]) + e["msg"].removeprefix("Value error, ") for e in exc.errors())
        sys.exit(f"fibril: {msg}")


def _setting_name(loc: tuple[int | str, ...]) -> str:
    """'field (FIBRIL_FIELD): ' for an error message, so the person knows which setting to change."""
    if not loc:
        return ""
    env = str(loc[0]).upper()
    env = env if env.startswith("FIBRIL_") else f"FIBRIL_{env}"
    return f"{str(loc[0]).lower().removeprefix('fibril_')} ({env}): "


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from ..api import create_app

    settings = _settings(args)
    problem = _rig_setup_problem(settings)
    if problem:
        sys.exit(f"fibril: {problem}")
    app = create_app(settings)
    print(f"fibril console on http://{settings.host}:{settings.port}/ (database {settings.resolved_database_url})", flush=True)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="info", ws="websockets-sansio",
                ws_per_message_deflate=False, timeout_graceful_shutdown=3)
    return 0


def _rig_setup_problem(settings: Settings) -> str | None:
    """Why the configured hardware rig cannot be built (checked before the server starts), or None."""
    if settings.rig_backend == "sim":
        return None
    from .. import calibrations
    from ..storage.db import make_engine, make_session_factory, upgrade

    url = settings.resolved_database_url
    if url.startswith("sqlite"):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(url)
    engine = make_engine(url)
    try:
        with make_session_factory(engine)() as s:
            chosen = calibrations.selected(s, settings.rig_name)
    finally:
        engine.dispose()
    if chosen is None:
        return (f"rig {settings.rig_name!r} ({settings.rig_backend}) has no selected calibration record; add one with "
                f"`fibril calibration add FILE --select` (FIBRIL_RIG_NAME names the rig)")
    if settings.rig_settings_file is None or not settings.rig_settings_file.is_file():
        return f"the {settings.rig_backend} backend needs FIBRIL_RIG_SETTINGS_FILE: a JSON file of its connection settings"
    return None


def db_upgrade(args: argparse.Namespace) -> int:
    from ..storage.db import upgrade

    settings = _settings(args)
    if settings.resolved_database_url.startswith("sqlite"):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    upgrade(settings.resolved_database_url)
    print(f"database at head: {settings.resolved_database_url}")
    return 0
