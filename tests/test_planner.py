"""One planner for manual runs and queues: the queue refuses at creation every item a manual run would refuse.

In-process (FastAPI's TestClient on a console with the realistic twin): one table of bad
requests goes through POST /api/runs and POST /api/queue; both answer with the same status and
name the same field, and neither stores anything.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.api import create_app
from app.console import Console
from app.settings import Settings

STEP = {"kind": "step", "preload_uN": 0.1, "step_uN": 0.2, "step_at_s": 0.5, "duration_s": 1.0}


@pytest.fixture(scope="module")
def http(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = Settings(data_dir=tmp_path_factory.mktemp("planner"), viser_enabled=False, loop_process=False)
    with TestClient(create_app(settings, Console(settings)), base_url="http://127.0.0.1:8000") as client:
        yield client


def _ids(http: TestClient) -> dict[str, int]:
    ok = http.post("/api/samples", json={"label": "P-ok", "diameter_nm": 200, "length_um": 50})
    short = http.post("/api/samples", json={"label": "P-nolength", "diameter_nm": 200})
    assert ok.status_code == 201 and short.status_code == 201, (ok.text, short.text)
    return {"ok": ok.json()["id"], "nolength": short.json()["id"]}


def _bad_requests(ids: dict[str, int]) -> list[tuple[str, dict[str, Any], int, str]]:
    """(what, request, status, the field the error names)."""
    ok = ids["ok"]
    return [
        ("no such sample", {"sample_id": 99_999, "protocol": STEP}, 404, "sample 99999"),
        ("sample without a length", {"sample_id": ids["nolength"], "protocol": STEP}, 422, "sample_id"),
        ("neither protocol nor protocol_id", {"sample_id": ok}, 422, "protocol"),
        ("no such saved protocol", {"sample_id": ok, "protocol_id": 99_999}, 404, "protocol 99999"),
        ("above the rig's force limit", {"sample_id": ok, "protocol": {**STEP, "step_uN": 900}}, 422, "step_uN"),
        ("a frequency the loop cannot sample", {"sample_id": ok, "protocol": {"kind": "dma", "frequencies_hz": [1, 60]}},
         422, "frequencies_hz"),
        ("a nominal the MEC cannot run", {"sample_id": ok, "protocol": STEP,
                                          "controller": {"kind": "2dof-mec", "nominal": {"kc_n_per_m": 1000}}}, 422, "nominal"),
        ("a controller predicted to overshoot", {"sample_id": ok, "protocol": STEP, "controller": {"kind": "2dof-mec"}},
         422, "controller"),
    ]


def _where(r: Any) -> str:
    detail = r.json()["detail"]
    if isinstance(detail, str):
        return detail
    return " ".join(str(p) for p in detail[0]["loc"]) + " " + detail[0]["msg"]


def test_the_queue_refuses_at_creation_every_item_a_manual_run_refuses(http: TestClient) -> None:
    ids = _ids(http)
    runs_before = len(http.get("/api/runs").json())
    queues_before = len(http.get("/api/queue").json())
    for what, body, code, field in _bad_requests(ids):
        manual = http.post("/api/runs", json=body)
        queued = http.post("/api/queue", json={"items": [{"sample_id": ids["ok"], "protocol": STEP}, body]})
        assert manual.status_code == code, (what, manual.text)
        assert queued.status_code == code, (what, queued.text)
        assert field in _where(manual) and field in _where(queued), (what, _where(manual), _where(queued))
        if not isinstance(queued.json()["detail"], str):
            assert queued.json()["detail"][0]["loc"][:3] == ["body", "items", 1], what
    assert len(http.get("/api/runs").json()) == runs_before
    assert len(http.get("/api/queue").json()) == queues_before


def test_results_filter_by_every_controller_kind_including_auto(http: TestClient) -> None:
    for kind in ("auto", "fb", "2dof", "2dof-mec"):
        r = http.get("/api/results", params={"kind": "step", "controller": kind})
        assert r.status_code == 200, (kind, r.text)
        assert all(row["controller"] == kind for row in r.json()["rows"])
    assert http.get("/api/results", params={"kind": "step", "controller": "pid"}).status_code == 422
