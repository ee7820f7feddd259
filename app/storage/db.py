"""Engines, sessions and schema upgrades for SQLite (default, WAL) and PostgreSQL (psycopg 3)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

MIGRATIONS_DIR = Path(__file__).resolve().parents[2] / "migrations"

DATABASE_MARKER = ".fibril-database"
"""A file beside a SQLite database, written when the database is made: its data directory had one."""


def sqlite_path(url: str) -> Path | None:
    """The file of a SQLite URL (sqlite:///path), or None for another database."""
    prefix = "sqlite:///"
    return Path(url[len(prefix):]) if url.startswith(prefix) and url != prefix + ":memory:" else None


def make_engine(url: str, busy_timeout_s: float = 30.0) -> Engine:
    """Engine for `url`; SQLite gets WAL, foreign keys and a busy timeout (how long a write waits for a lock
    another connection holds) on every connection."""
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": busy_timeout_s})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        return engine
    if url.startswith("postgresql://"):
        url = "postgresql+psycopg://" + url[len("postgresql://"):]
    return create_engine(url, pool_pre_ping=True)


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    """Session factory that keeps loaded objects readable after commit."""
    return sessionmaker(engine, expire_on_commit=False)


def alembic_config(url: str) -> Config:
    """Alembic configuration pointing at the project's migrations for `url`."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    """Migrate the database at `url` to `revision` (creating it if new); a SQLite file gets its marker beside it."""
    command.upgrade(alembic_config(url), revision)
    path = sqlite_path(url)
    if path is not None:
        marker = path.parent / DATABASE_MARKER
        if not marker.exists():
            from datetime import datetime, timezone

            marker.write_text(f"{path.name}, made {datetime.now(timezone.utc).isoformat(timespec='seconds')}\n")


def downgrade(url: str, revision: str = "base") -> None:
    """Migrate the database at `url` down to `revision`."""
    command.downgrade(alembic_config(url), revision)
