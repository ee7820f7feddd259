"""Domain errors: what the console refuses, and why. The API answers each in one place
(`app.api.problems.domain_error`): NotFound 404, Conflict 409, Unprocessable 422 naming the field,
CorruptData 500 naming what is damaged."""

from __future__ import annotations


class DomainError(Exception):
    """A request the console refuses; `status_code` is the HTTP answer the API gives it."""

    status_code = 400


class NotFound(DomainError, LookupError):
    """A resource that does not exist."""

    status_code = 404


class Conflict(DomainError, RuntimeError):
    """The request cannot be done in the present state (rig busy, run already ended)."""

    status_code = 409


class Unprocessable(DomainError, ValueError):
    """A well-formed request that cannot be carried out; `loc` names the field."""

    status_code = 422

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message


class CorruptData(DomainError, RuntimeError):
    """Stored data that cannot be read back (a damaged chunk, a gap): the message names the run and the chunk."""

    status_code = 500
