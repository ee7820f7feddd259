"""`fibril serve` and `fibril db upgrade`."""

from __future__ import annotations

import argparse
import errno
import fcntl
import os
import socket
import sys
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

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
    init = dbsub.add_parser("init", help="create an empty database (also where this data directory had one that is "
                            "now missing)")
    init.add_argument("--data-dir", type=Path)
    init.set_defaults(func=db_upgrade)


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


LOCK_NAME = "console.lock"
"""The lock file in the data directory that one console at a time holds (its PID inside)."""

_held: list[Any] = []
"""The open lock file (and, on PostgreSQL, the connection holding the rig's lock): held until the process ends."""


def lock_data_dir(data_dir: Path) -> IO[str]:
    """Take the data directory's exclusive lock (flock on LOCK_NAME), or exit naming the console that holds it.

    The lock is the kernel's: it goes with the process, however that ends (a SIGKILL too), so a stale
    lock file never blocks the next start."""
    data_dir.mkdir(parents=True, exist_ok=True)
    path = data_dir / LOCK_NAME
    f = open(path, "a+", encoding="utf-8")  # noqa: SIM115 (kept open: the lock lives as long as the file is open)
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip()
        f.close()
        who = f"PID {holder}" if holder.isdigit() else "PID unknown"
        sys.exit(f"fibril: another console ({who}) is running on the data directory {data_dir.resolve()} (it holds "
                 f"{path.resolve()}); stop that console first, or give this one its own FIBRIL_DATA_DIR")
    f.seek(0)
    f.truncate()
    f.write(f"{os.getpid()}\n")
    f.flush()
    _held.append(f)
    return f


def rig_lock_key(rig_name: str) -> int:
    """The PostgreSQL advisory lock key of a rig name (a signed 64-bit number, the same in every console)."""
    import hashlib

    return int.from_bytes(hashlib.sha256(f"fibril rig {rig_name}".encode()).digest()[:8], "big", signed=True)


def lock_rig_on_server(settings: Settings) -> None:
    """On a shared PostgreSQL database: hold the rig name's advisory lock for as long as this process runs, or exit
    naming the rig another console already runs (two consoles on one rig would both drive it and recover its runs).
    SQLite needs none: one data directory, one database, one console."""
    url = settings.resolved_database_url
    if not url.startswith("postgresql"):
        return
    from ..storage.db import make_engine

    engine = make_engine(url)
    try:
        conn = engine.connect()
    except Exception as exc:  # noqa: BLE001 — an unreachable server: said here in one line
        sys.exit(f"fibril: cannot reach the database {engine.url.render_as_string(hide_password=True)}: "
                 f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
    from sqlalchemy import text

    got = conn.execute(text("SELECT pg_try_advisory_lock(:k)"), {"k": rig_lock_key(settings.rig_name)}).scalar()
    conn.commit()
    if not got:
        conn.close()
        sys.exit(f"fibril: another console on this database runs rig {settings.rig_name!r} (it holds the rig's lock on "
                 f"the PostgreSQL server); give this console its own FIBRIL_RIG_NAME, or stop the other one first")
    _held.append(conn)  # the lock lives as long as this connection


def bind_port(host: str, port: int) -> socket.socket:
    """A listening socket on host:port, bound before start-up does anything, or exit saying the port is taken."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                             flags=socket.AI_PASSIVE)[0]
        sock = socket.socket(family, kind, proto)
    except OSError as exc:
        sys.exit(f"fibril: cannot listen on {host}:{port}: {exc}")
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port in TIME_WAIT, never one that listens
        sock.bind(address)
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        hint = (" (another console or program is listening there); choose another with --port or FIBRIL_PORT"
                if exc.errno == errno.EADDRINUSE else "")
        sys.exit(f"fibril: cannot listen on {host}:{port}: {exc.strerror}{hint}")
    return sock


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from ..api import create_app
    from ._server import server_config

    settings = _settings(args)
    # Before anything that cannot be undone (migrations, recovering interrupted runs, the loop, the rig): the
    # data directory's lock, then the port, so a second console on either stops here and changes nothing.
    lock_data_dir(settings.data_dir)
    lock_rig_on_server(settings)
    sock = bind_port(settings.host, settings.port)
    problem = database_problem(settings) or _rig_setup_problem(settings)
    if problem:
        sys.exit(f"fibril: {problem}")
    app = create_app(settings)
    port = sock.getsockname()[1]
    print(f"fibril console on http://{settings.host}:{port}/ (database {settings.resolved_database_url}, "
          f"PID {os.getpid()})", flush=True)
    server = uvicorn.Server(server_config(app, settings, port))
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:
        pass
    if not server.started:
        sys.exit("fibril: the console did not start (see the log above)")
    return 0


def database_problem(settings: Settings) -> str | None:
    """Why the SQLite database cannot be used as it is (damaged, or missing where there was one), or None.

    A new data directory gets a new database; one whose marker says it had a database, but where the file is
    gone, is refused (a wrong mount or a deleted file would otherwise start an empty database without a word)."""
    import sqlite3

    from ..storage.db import DATABASE_MARKER, sqlite_path

    path = sqlite_path(settings.resolved_database_url)
    if path is None:
        return None
    marker = path.parent / DATABASE_MARKER
    if not path.exists():
        if marker.exists():
            return (f"the database {path} is missing, but this data directory had one ({marker.read_text().strip()}); "
                    f"restore it from a backup, or start an empty one with `fibril db init --data-dir {settings.data_dir}`")
        return None
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            con.execute("PRAGMA schema_version").fetchone()  # reads the file's header page
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        return f"cannot open the database {path}: {exc}; restore it from a backup (or move it aside and `fibril db init`)"
    return None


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
