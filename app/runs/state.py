"""Run states and the transitions allowed between them."""

from __future__ import annotations

from enum import Enum

from ..errors import Conflict


class RunStatus(str, Enum):
    """Lifecycle of a run."""

    PENDING = "pending"
    RUNNING = "running"
    COMPLETED = "completed"
    ABORTED = "aborted"
    FAILED = "failed"
    INTERRUPTED = "interrupted"

    @property
    def finished(self) -> bool:
        return self in _FINISHED


_FINISHED = {RunStatus.COMPLETED, RunStatus.ABORTED, RunStatus.FAILED, RunStatus.INTERRUPTED}

_ALLOWED: dict[RunStatus, frozenset[RunStatus]] = {
    RunStatus.PENDING: frozenset({RunStatus.RUNNING, RunStatus.ABORTED, RunStatus.FAILED, RunStatus.INTERRUPTED}),
    RunStatus.RUNNING: frozenset({RunStatus.COMPLETED, RunStatus.ABORTED, RunStatus.FAILED, RunStatus.INTERRUPTED}),
    RunStatus.COMPLETED: frozenset(),
    RunStatus.ABORTED: frozenset(),
    RunStatus.FAILED: frozenset(),
    RunStatus.INTERRUPTED: frozenset(),
}


class IllegalTransition(Conflict):
    """A run was asked to move to a state it cannot reach from where it is (the API answers 409)."""


def check_transition(current: RunStatus, new: RunStatus) -> None:
    """Raise IllegalTransition unless current → new is allowed."""
    if new not in _ALLOWED[current]:
        raise IllegalTransition(f"a run that is {current.value} cannot become {new.value}")
