"""/api/queue: ordered run lists started one after the other; pause, resume, cancel."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, status
from sqlalchemy import select

from ..errors import NotFound
from ..runs.queue import QueueStatus
from ..sequences import QueueCreate
from ..storage.models import RunQueue
from .deps import ConsoleDep, SessionDep
from .problems import DB_ID_MAX, responses
from .schemas import QueueRead

router = APIRouter(prefix="/api/queue", tags=["queue"])

QueueId = Annotated[int, Path(ge=1, le=DB_ID_MAX, description="queue id")]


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
