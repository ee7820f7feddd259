"""Alembic revisions against the models: upgrade gives exactly their schema, downgrade removes it, on every backend.

SQLite always; PostgreSQL too when FIBRIL_TEST_POSTGRES_URL names a server whose role may create databases (each
test gets a new database, dropped afterwards).
"""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, inspect, text
from sqlalchemy.exc import IntegrityError

from app.storage.db import alembic_config, downgrade, make_engine, upgrade
from app.storage.models import Base
from conftest import POSTGRES_ENV, POSTGRES_URL, fresh_database

MODEL_TABLES = set(Base.metadata.tables)
HEAD = ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def _backends() -> list[object]:
    return [
        pytest.param("sqlite", id="sqlite"),
        pytest.param("postgresql", id="postgresql", marks=[pytest.mark.postgres] + ([] if POSTGRES_URL else [
            pytest.mark.skip(reason=f"{POSTGRES_ENV} is not set (a PostgreSQL server whose role may create databases)")])),
    ]


@pytest.fixture(params=_backends())
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """URL of a new empty database (a SQLite file, or a PostgreSQL database dropped afterwards)."""
    with fresh_database(request.param, tmp_path) as url:
        yield url


def _tables(engine: Engine) -> set[str]:
    return set(inspect(engine).get_table_names())


def _schema_diff(engine: Engine) -> list[object]:
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True, "compare_server_default": True})
        return list(compare_metadata(ctx, Base.metadata))


def _revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def test_models_hold_the_core_tables() -> None:
    assert {"samples", "protocols", "runs", "run_chunks", "run_events"} <= MODEL_TABLES
    assert HEAD is not None


def test_upgrade_gives_the_models_schema_and_downgrade_removes_it(db_url: str) -> None:
    upgrade(db_url)
    engine = make_engine(db_url)
    try:
        assert _tables(engine) == MODEL_TABLES | {"alembic_version"}
        assert _schema_diff(engine) == []
        assert _revision(engine) == HEAD

        upgrade(db_url)  # at head already: nothing to do, nothing breaks
        assert _schema_diff(engine) == []

        downgrade(db_url, "base")
        assert _tables(engine) == {"alembic_version"}
        assert _revision(engine) is None
        # Against an empty schema the comparison must see every model table missing (so the check above can fail).
        missing = {d[1].name for d in _schema_diff(engine) if isinstance(d, tuple) and d[0] == "add_table"}
        assert missing == MODEL_TABLES

        upgrade(db_url)
        assert _tables(engine) == MODEL_TABLES | {"alembic_version"}
        assert _schema_diff(engine) == []
    finally:
        engine.dispose()


def test_foreign_keys_are_enforced(db_url: str) -> None:
    upgrade(db_url)
    engine = make_engine(db_url)
    now = datetime.now(timezone.utc)
    run_row = {"kind": "step", "status": "completed", "controller_kind": "fb", "protocol": "{}", "controller": "{}",
               "rig": "{}", "sample_snapshot": "{}", "columns": "[]", "period_s": 1e-3, "expected_ticks": 1,
               "stored_ticks": 0, "created_at": now}
    insert_run = text("INSERT INTO runs (sample_id, kind, status, controller_kind, protocol, controller, rig, "
                      "sample_snapshot, columns, period_s, expected_ticks, stored_ticks, created_at) VALUES "
                      "(:sample_id, :kind, :status, :controller_kind, :protocol, :controller, :rig, :sample_snapshot, "
                      ":columns, :period_s, :expected_ticks, :stored_ticks, :created_at)")
    try:
        with pytest.raises(IntegrityError), engine.begin() as conn:
            conn.execute(insert_run, {**run_row, "sample_id": 12345})
        with engine.begin() as conn:
            sid = conn.execute(text("INSERT INTO samples (label, created_at, updated_at) VALUES ('s', :t, :t) "
                                    "RETURNING id"), {"t": now}).scalar_one()
            conn.execute(insert_run, {**run_row, "sample_id": sid})
        # A sample with runs cannot be deleted (ondelete RESTRICT): its runs are never dropped with it.
        with pytest.raises(IntegrityError), engine.begin() as conn:
            conn.execute(text("DELETE FROM samples WHERE id = :id"), {"id": sid})
        with engine.connect() as conn:
            assert conn.execute(text("SELECT count(*) FROM runs")).scalar_one() == 1
    finally:
        engine.dispose()


def test_sqlite_connections_use_wal_and_foreign_keys(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'fibril.sqlite'}"
    upgrade(url)
    engine = make_engine(url)
    try:
        for _ in range(2):  # a fresh pooled connection each time gets the pragmas too
            with engine.connect() as conn:
                assert conn.exec_driver_sql("PRAGMA journal_mode").scalar_one() == "wal"
                assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar_one() == 1
            engine.dispose()
    finally:
        engine.dispose()


def test_0004_keeps_existing_samples_intact_and_queue_items_without_the_override(db_url: str) -> None:
    """Rows written before revision 0004: their samples are not marked ruptured, their queue items have no override."""
    upgrade(db_url, "0003")
    engine = make_engine(db_url)
    now = datetime.now(timezone.utc)
    try:
        with engine.begin() as conn:
            sid = conn.execute(text("INSERT INTO samples (label, created_at, updated_at) VALUES ('old', :t, :t) "
                                    "RETURNING id"), {"t": now}).scalar_one()
            qid = conn.execute(text("INSERT INTO queues (status, rest_s, stop_on_failure, created_at) VALUES "
                                    "('paused', 0, :yes, :t) RETURNING id"), {"t": now, "yes": True}).scalar_one()
            conn.execute(text("INSERT INTO queue_items (queue_id, position, sample_id, protocol, controller, status) "
                              "VALUES (:q, 0, :s, '{}', '{}', 'pending')"), {"q": qid, "s": sid})
            conn.execute(text("INSERT INTO runs (sample_id, kind, status, controller_kind, protocol, controller, rig, "
                              "sample_snapshot, columns, period_s, expected_ticks, stored_ticks, created_at) VALUES "
                              "(:s, 'step', 'completed', 'fb', '{}', '{}', '{}', '{}', '[]', 0.001, 1, 0, :t)"),
                         {"s": sid, "t": now})
        upgrade(db_url)
        with engine.connect() as conn:
            assert conn.execute(text("SELECT ruptured_at, ruptured_run_id FROM samples")).one() == (None, None)
            assert conn.execute(text("SELECT allow_ruptured FROM queue_items")).scalar_one() in (False, 0)
        assert _schema_diff(engine) == []
        downgrade(db_url, "0003")
        with engine.connect() as conn:
            assert conn.execute(text("SELECT count(*) FROM queue_items")).scalar_one() == 1
            assert conn.execute(text("SELECT count(*) FROM runs")).scalar_one() == 1
    finally:
        engine.dispose()
