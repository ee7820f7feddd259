"""/api/queue: ordered run lists started one after the other; pause, resume, cancel."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, status
from pydantic import BaseModel
from sqlalchemy import select

from ..errors import NotFound
from ..runs.queue import QueueStatus
from ..sequences import QueueCreate
from ..storage.models import RunQueue
from .deps import ConsoleDep, SessionDep
from .problems import DB_ID_MAX, responses
from .schemas import UtcDatetime

router = APIRouter(prefix="/api/queue", tags=["queue"])

QueueId = Annotated[int, Path(ge=1, le=DB_ID_MAX, description="queue id")]


class QueueItemRead(BaseModel):
    position: int
    sample_id: int
    protocol: dict[str, Any]
    controller: dict[str, Any]
    status: str
    run_id: int | None
    error: str | None


class QueueRead(BaseModel):
    id: int
    name: str | None
    status: str
    rest_s: float
    stop_on_failure: bool
    reason: str | None
    created_at: UtcDatetime
    started_at: UtcDatetime | None
    ended_at: UtcDatetime | None
    items: list[QueueItemRead]

    @classmethod
    def of(cls, q: RunQueue) -> QueueRead:
        return cls(id=q.id, name=q.name, status=q.status, rest_s=q.rest_s, stop_on_failure=q.stop_on_failure,
                   reason=q.reason, created_at=q.created_at, started_at=q.started_at, ended_at=q.ended_at,
                   items=[QueueItemRead(position=i.position, sample_id=i.sample_id, protocol=i.protocol,
                                        controller=i.controller, status=i.status, run_id=i.run_id, error=i.error)
                          for i in q.items])


def _read(session: SessionDep, queue_id: int) -> QueueRead:
    session.expire_all()
    q = session.get(RunQueue, queue_id)
    if q is None:
        raise NotFound(f"queue {queue_id} does not exist")
    return QueueRead.of(q)


@router.post("", response_model=QueueRead, status_code=status.HTTP_201_CREATED, responses=responses(404, 409))
def create_queue(body: QueueCreate, console: ConsoleDep, session: SessionDep) -> QueueRead:
    """Queue runs; the console starts them in order whenever the rig is idle."""
    assert console.queue is not None
    return _read(session, console.queue.create(body))


@router.get("", response_model=list[QueueRead])
def list_queues(
    session: SessionDep,
    status_: Annotated[QueueStatus | None, Query(alias="status")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[QueueRead]:
    q = select(RunQueue)
    if status_:
        q = q.where(RunQueue.status == status_.value)
    return [QueueRead.of(x) for x in session.scalars(q.order_by(RunQueue.id.desc()).limit(limit)).all()]


@router.get("/{queue_id}", response_model=QueueRead, responses=responses(404))
def get_queue(queue_id: QueueId, session: SessionDep) -> QueueRead:
    return _read(session, queue_id)


@router.post("/{queue_id}/pause", response_model=QueueRead, responses=responses(404, 409))
def pause_queue(queue_id: QueueId, console: ConsoleDep, session: SessionDep) -> QueueRead:
    """Start no further runs (the current one finishes); the rig is free for runs by hand meanwhile."""
    assert console.queue is not None
    console.queue.pause(queue_id)
    return _read(session, queue_id)


@router.post("/{queue_id}/resume", response_model=QueueRead, responses=responses(404, 409))
def resume_queue(queue_id: QueueId, console: ConsoleDep, session: SessionDep) -> QueueRead:
    assert console.queue is not None
    console.queue.resume(queue_id)
    return _read(session, queue_id)


@router.post("/{queue_id}/cancel", response_model=QueueRead, responses=responses(404, 409))
def cancel_queue(queue_id: QueueId, console: ConsoleDep, session: SessionDep) -> QueueRead:
    """Abort the queue's running run and cancel its pending items."""
    assert console.queue is not None
    console.queue.cancel(queue_id)
    if console.manager is not None:
        console.manager.wait_idle(2.0)
    return _read(session, queue_id)
