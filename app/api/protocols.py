"""/api/protocols: saved protocol templates."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, status
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from ..errors import Conflict, NotFound
from ..storage.models import SavedProtocol
from .deps import SessionDep
from .problems import DB_ID_MAX, responses
from .schemas import ProtocolCreate, ProtocolRead

router = APIRouter(prefix="/api/protocols", tags=["protocols"])

ProtocolId = Annotated[int, Path(ge=1, le=DB_ID_MAX, description="saved protocol id")]


@router.get("", response_model=list[ProtocolRead])
def list_protocols(session: SessionDep) -> list[ProtocolRead]:
    return [ProtocolRead.of(p) for p in session.scalars(select(SavedProtocol).order_by(SavedProtocol.id)).all()]


@router.post("", response_model=ProtocolRead, status_code=status.HTTP_201_CREATED, responses=responses(409))
def create_protocol(body: ProtocolCreate, session: SessionDep) -> ProtocolRead:
    """Save a validated protocol under a new name."""
    if session.scalar(select(SavedProtocol.id).where(SavedProtocol.name == body.name)) is not None:
        raise Conflict(f"a protocol named {body.name!r} exists already")
    p = SavedProtocol(name=body.name, kind=body.protocol.kind, document=body.protocol.model_dump(mode="json"))
    session.add(p)
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(f"a protocol named {body.name!r} exists already") from None
    return ProtocolRead.of(p)


@router.get("/{protocol_id}", response_model=ProtocolRead, responses=responses(404))
def get_protocol(protocol_id: ProtocolId, session: SessionDep) -> ProtocolRead:
    p = session.get(SavedProtocol, protocol_id)
    if p is None:
        raise NotFound(f"protocol {protocol_id} does not exist")
    return ProtocolRead.of(p)


@router.delete("/{protocol_id}", status_code=status.HTTP_204_NO_CONTENT, responses=responses(404))
def delete_protocol(protocol_id: ProtocolId, session: SessionDep) -> None:
    """Delete a template (runs keep their own snapshot of it)."""
    p = session.get(SavedProtocol, protocol_id)
    if p is None:
        raise NotFound(f"protocol {protocol_id} does not exist")
    session.delete(p)
    session.commit()
