"""Helpers of the in-process router tests (`app_client`): samples, protocols, what is stored."""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select

from app.storage import models

FINISHED = {"completed", "aborted", "failed", "interrupted"}

_TABLES = {
    "samples": models.Sample, "protocols": models.SavedProtocol, "runs": models.Run, "run_chunks": models.RunChunk,
    "run_events": models.RunEvent, "queues": models.RunQueue, "queue_items": models.QueueItem,
    "calibrations": models.CalibrationRecord,
}


def stored(client: Any) -> dict[str, int]:
    """Rows in every table of the console's database (whatever the backend), read past the API."""
    sessions = client.app.state.console.sessions
    with sessions() as s:
        return {name: int(s.scalar(select(func.count()).select_from(model)) or 0) for name, model in _TABLES.items()}


def sample(client: Any, label: str, **fields: Any) -> dict[str, Any]:
    r = client.post("/api/samples", json={"label": label, **fields})
    assert r.status_code == 201, r.text
    return r.json()  # type: ignore[no-any-return]


def locs(r: Any) -> list[list[Any]]:
    """The `loc` of every error in a 422 answer."""
    return [e["loc"] for e in r.json()["detail"]]


def step(**kw: Any) -> dict[str, Any]:
    """A short step (0.5 s at the twin's 1 ms loop)."""
    return {"kind": "step", "preload_uN": 0.1, "step_uN": 0.3, "step_at_s": 0.2, "duration_s": 0.5, **kw}
