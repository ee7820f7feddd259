"""Domain errors; the API turns them into HTTP answers (404, 409, 422)."""

from __future__ import annotations


class NotFound(LookupError):
    """A resource that does not exist."""


class Conflict(RuntimeError):
    """The request cannot be done in the present state (rig busy, run already ended)."""


class Unprocessable(ValueError):
    """A well-formed request that cannot be carried out; `loc` names the field."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message
