"""Dependencies shared by the routers."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from ..console import Console
from ..runs.manager import RunManager


def get_console(request: Request) -> Console:
    console: Console = request.app.state.console
    return console


ConsoleDep = Annotated[Console, Depends(get_console)]


def get_session(console: ConsoleDep) -> Iterator[Session]:
    assert console.sessions is not None
    with console.sessions() as s:
        yield s


SessionDep = Annotated[Session, Depends(get_session)]


def get_manager(console: ConsoleDep) -> RunManager:
    assert console.manager is not None
    return console.manager


ManagerDep = Annotated[RunManager, Depends(get_manager)]
