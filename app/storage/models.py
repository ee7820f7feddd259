"""SQLAlchemy 2 models of the sample database (SI units in every column).

The schema is created and evolved by the Alembic revisions in `migrations/`, never by
`create_all`; a test compares the two.
"""

from __future__ import annotations

from datetime import date, datetime, timezone
from typing import Any

from sqlalchemy import JSON, Boolean, Date, MetaData, DateTime, Float, ForeignKey, Index, Integer, LargeBinary, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> datetime:
    """Timezone-aware now in UTC."""
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    """Declarative base with a naming convention so constraints have stable names on every backend."""

    metadata = MetaData(naming_convention={
        "ix": "ix_%(column_0_label)s",
        "uq": "uq_%(table_name)s_%(column_0_name)s",
        "ck": "ck_%(table_name)s_%(constraint_name)s",
        "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
        "pk": "pk_%(table_name)s",
    })


class Sample(Base):
    """A fibril specimen with its metadata and the length measured under the microscope."""

    __tablename__ = "samples"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    label: Mapped[str] = mapped_column(String(200), unique=True)
    species: Mapped[str | None] = mapped_column(String(200), index=True)
    tissue: Mapped[str | None] = mapped_column(String(200), index=True)
    donor_age: Mapped[str | None] = mapped_column(String(100))
    diameter_m: Mapped[float | None] = mapped_column(Float)
    diameter_uncertainty_m: Mapped[float | None] = mapped_column(Float)
    """Standard uncertainty of the diameter [m] (None: not stated)."""
    diameter_method: Mapped[str | None] = mapped_column(String(20))
    """How the diameter was measured: AFM, SEM, TEM, optical or other (`app.api.schemas.DiameterMethod`)."""
    length_m: Mapped[float | None] = mapped_column(Float)
    notes: Mapped[str | None] = mapped_column(Text)
    ruptured_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    """when the fibril was found ruptured (a run's outcome, or the operator); None: intact as far as the console knows."""
    ruptured_run_id: Mapped[int | None] = mapped_column(Integer)
    """the run that ended `ruptured` on it (no foreign key: runs are never deleted); None when the operator marked it."""
    slack_x_p_m: Mapped[float | None] = mapped_column(Float)
    """piezo position at which the fibril was found just taut (find slack); runs measure strain from here."""
    slack_length_m: Mapped[float | None] = mapped_column(Float)
    """the fibril's length at that position, L0 (the measured length moved by the slack's offset from where it was measured)."""
    slack_length_sd_m: Mapped[float | None] = mapped_column(Float)
    """the uncertainty of slack_x_p_m and slack_length_m (half the bracket the search leaves) [m]."""
    slack_found_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)

    runs: Mapped[list[Run]] = relationship(back_populates="sample", order_by="Run.id")


class SavedProtocol(Base):
    """A named protocol template (the validated document, as the API takes it)."""

    __tablename__ = "protocols"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    kind: Mapped[str] = mapped_column(String(20))
    document: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)


class Run(Base):
    """One test on one sample, with everything needed to reproduce it from the database alone."""

    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sample_id: Mapped[int] = mapped_column(ForeignKey("samples.id", ondelete="RESTRICT"), index=True)
    kind: Mapped[str] = mapped_column(String(20), index=True)
    status: Mapped[str] = mapped_column(String(20), index=True)
    rig_name: Mapped[str | None] = mapped_column(String(100), index=True)
    """The rig (FIBRIL_RIG_NAME) of the console that ran it; None for runs from before rigs were named."""
    outcome: Mapped[str | None] = mapped_column(String(40))
    controller_kind: Mapped[str] = mapped_column(String(20))
    protocol: Mapped[dict[str, Any]] = mapped_column(JSON)
    controller: Mapped[dict[str, Any]] = mapped_column(JSON)
    rig: Mapped[dict[str, Any]] = mapped_column(JSON)
    sample_snapshot: Mapped[dict[str, Any]] = mapped_column(JSON)
    columns: Mapped[list[str]] = mapped_column(JSON)
    period_s: Mapped[float] = mapped_column(Float)
    expected_ticks: Mapped[int] = mapped_column(Integer)
    stored_ticks: Mapped[int] = mapped_column(Integer, default=0)
    results: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    timing: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    failure_reason: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))

    sample: Mapped[Sample] = relationship(back_populates="runs")
    chunks: Mapped[list[RunChunk]] = relationship(
        back_populates="run", order_by="RunChunk.seq0", cascade="all, delete-orphan", passive_deletes=True
    )
    events: Mapped[list[RunEvent]] = relationship(
        back_populates="run", order_by="RunEvent.id", cascade="all, delete-orphan", passive_deletes=True
    )


class RunChunk(Base):
    """A packed block of consecutive ticks of a run: rows from `seq0` to `seq0 + n − 1`."""

    __tablename__ = "run_chunks"
    __table_args__ = (UniqueConstraint("run_id", "seq0", name="uq_run_chunks_run_id_seq0"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    seq0: Mapped[int] = mapped_column(Integer)
    n: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)

    run: Mapped[Run] = relationship(back_populates="chunks")


class RunSummary(Base):
    """Per-block figures of a run's ticks at one level (`block` ticks a block): blocks `block0` … `block0 + n − 1`.

    The blob (`chunks.pack`) is an (n × 5·columns) float64 array: per block and column its minimum, maximum,
    mean, and the seq of its minimum and of its maximum (`app/runs/summary.py`).
    """

    __tablename__ = "run_summaries"
    __table_args__ = (UniqueConstraint("run_id", "block", "block0", name="uq_run_summaries_run_id_block_block0"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    block: Mapped[int] = mapped_column(Integer)
    block0: Mapped[int] = mapped_column(Integer)
    n: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class RunEvent(Base):
    """Something that happened during a run (start, end, limit hit, rupture, abort), at a tick."""

    __tablename__ = "run_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int | None] = mapped_column(Integer)
    kind: Mapped[str] = mapped_column(String(40))
    message: Mapped[str] = mapped_column(Text, default="")
    data: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    run: Mapped[Run] = relationship(back_populates="events")


class RunQueue(Base):
    """An ordered list of runs the console starts one after the other when the rig is idle."""

    __tablename__ = "queues"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200))
    status: Mapped[str] = mapped_column(String(20), index=True)
    rig_name: Mapped[str | None] = mapped_column(String(100), index=True)
    """The rig whose console runs the queue; only that console starts, pauses or recovers it."""
    rest_s: Mapped[float] = mapped_column(Float, default=0.0)
    stop_on_failure: Mapped[bool] = mapped_column(Boolean, default=True)
    reason: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))

    items: Mapped[list[QueueItem]] = relationship(
        back_populates="queue", order_by="QueueItem.position", cascade="all, delete-orphan", passive_deletes=True
    )


class QueueItem(Base):
    """One run of a queue: what to run, and the run it became."""

    __tablename__ = "queue_items"
    __table_args__ = (UniqueConstraint("queue_id", "position", name="uq_queue_items_queue_id_position"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    queue_id: Mapped[int] = mapped_column(ForeignKey("queues.id", ondelete="CASCADE"))
    position: Mapped[int] = mapped_column(Integer)
    sample_id: Mapped[int] = mapped_column(ForeignKey("samples.id", ondelete="RESTRICT"))
    protocol: Mapped[dict[str, Any]] = mapped_column(JSON)
    controller: Mapped[dict[str, Any]] = mapped_column(JSON)
    allow_ruptured: Mapped[bool] = mapped_column(Boolean, default=False)
    """start it even if its sample is marked ruptured by then (the operator's override)."""
    status: Mapped[str] = mapped_column(String(20))
    run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="SET NULL"))
    error: Mapped[str | None] = mapped_column(Text)

    queue: Mapped[RunQueue] = relationship(back_populates="items")


class CalibrationRecord(Base):
    """A rig's calibration (hardware.Calibration as `document`), dated; one per rig is selected for new runs."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig_name: Mapped[str] = mapped_column(String(100), index=True)
    calibrated_on: Mapped[date] = mapped_column(Date)
    kc_n_per_m: Mapped[float] = mapped_column(Float)
    document: Mapped[dict[str, Any]] = mapped_column(JSON)
    selected: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


Index("ix_runs_sample_kind", Run.sample_id, Run.kind)


class RigEvent(Base):
    """Something the rig did outside any run that later runs depend on (a tare: its offset and how it was measured)."""

    __tablename__ = "rig_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    rig_name: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(40), index=True)
    message: Mapped[str] = mapped_column(Text, default="")
    data: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
