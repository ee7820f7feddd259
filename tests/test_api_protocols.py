"""/api/protocols in process (`app_client`): saved templates round trip, refusals name the field and store nothing,
runs keep their own snapshot of a template."""

from __future__ import annotations

from typing import Any

import pytest
from api_util import FINISHED, locs, sample, step, stored
from conftest import wait_status

CREEP = {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.2, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 0.5}


def _save(c: Any, name: str, protocol: dict[str, Any]) -> dict[str, Any]:
    r = c.post("/api/protocols", json={"name": name, "protocol": protocol})
    assert r.status_code == 201, r.text
    return r.json()  # type: ignore[no-any-return]


def test_a_template_round_trips_through_save_read_list_and_delete(app_client: Any) -> None:
    saved = _save(app_client, "creep 0.8 µN", CREEP)
    assert saved["name"] == "creep 0.8 µN" and saved["kind"] == "creep"
    # The stored document is the protocol as sent, with the defaults of the fields not sent filled in.
    assert {k: saved["protocol"][k] for k in CREEP} == CREEP
    assert saved["protocol"]["recovery_s"] == 0.0 and saved["protocol"]["on_limit"] == "hold"
    assert app_client.get(f"/api/protocols/{saved['id']}").json() == saved
    other = _save(app_client, "step", step())
    assert [p["id"] for p in app_client.get("/api/protocols").json()] == [saved["id"], other["id"]]

    assert app_client.delete(f"/api/protocols/{saved['id']}").status_code == 204
    assert app_client.get(f"/api/protocols/{saved['id']}").status_code == 404
    r = app_client.delete(f"/api/protocols/{saved['id']}")
    assert r.status_code == 404 and str(saved["id"]) in r.json()["detail"]
    assert [p["id"] for p in app_client.get("/api/protocols").json()] == [other["id"]]


def test_a_second_template_with_a_name_is_409_and_the_first_is_kept(app_client: Any) -> None:
    first = _save(app_client, "my step", step())
    r = app_client.post("/api/protocols", json={"name": "my step", "protocol": CREEP})
    assert r.status_code == 409 and "'my step'" in r.json()["detail"], r.text
    assert app_client.get("/api/protocols").json() == [first]


@pytest.mark.parametrize("body, loc", [
    ({"protocol": step()}, ["body", "name"]),
    ({"name": "  ", "protocol": step()}, ["body", "name"]),
    ({"name": "n" * 201, "protocol": step()}, ["body", "name"]),
    ({"name": "x"}, ["body", "protocol"]),
    ({"name": "x", "protocol": step(), "owner": "me"}, ["body", "owner"]),
    ({"name": "x", "protocol": {"kind": "twist"}}, ["body", "protocol"]),
    ({"name": "x", "protocol": step(duration_s="long")}, ["body", "protocol", "step", "duration_s"]),
    ({"name": "x", "protocol": step(preload_uN=-1)}, ["body", "protocol", "step", "preload_uN"]),
    ({"name": "x", "protocol": step(wobble=1)}, ["body", "protocol", "step", "wobble"]),
    ({"name": "x", "protocol": {**CREEP, "hold_s": 0}}, ["body", "protocol", "creep", "hold_s"]),
    ({"name": "x", "protocol": {"kind": "dma", "cycles": 3}}, ["body", "protocol", "dma", "cycles"]),
    ({"name": "x", "protocol": {"kind": "dma", "frequencies_hz": [1.0, 600.0]}}, ["body", "protocol", "dma", "frequencies_hz", 1]),
    ({"name": "x", "protocol": {"kind": "ramp", "rate_uN_per_s": 0}}, ["body", "protocol", "ramp", "rate_uN_per_s"]),
    ({"name": "x", "protocol": step(on_limit="explode")}, ["body", "protocol", "step", "on_limit"]),
])
def test_a_bad_template_is_422_naming_the_field_and_stores_nothing(app_client: Any, body: dict[str, Any],
                                                                  loc: list[Any]) -> None:
    r = app_client.post("/api/protocols", json=body)
    assert r.status_code == 422 and loc in locs(r), r.text
    assert app_client.get("/api/protocols").json() == []


@pytest.mark.parametrize("protocol_id", ["0", "2147483648", "creep"])
def test_a_protocol_id_outside_1_to_2_31_is_422_naming_the_path(app_client: Any, protocol_id: str) -> None:
    for method in ("GET", "DELETE"):
        r = app_client.request(method, f"/api/protocols/{protocol_id}")
        assert r.status_code == 422 and locs(r) == [["path", "protocol_id"]], r.text


def test_a_run_from_a_template_keeps_its_snapshot_after_the_template_is_deleted(app_client: Any) -> None:
    s = sample(app_client, "templated", length_um=50.0)
    saved = _save(app_client, "short step", step(step_uN=0.4))
    r = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol_id": saved["id"]})
    assert r.status_code == 201, r.text
    run = wait_status(app_client, r.json()["id"], FINISHED)
    assert run["status"] == "completed" and run["protocol"] == saved["protocol"]
    assert app_client.delete(f"/api/protocols/{saved['id']}").status_code == 204
    assert app_client.get(f"/api/runs/{run['id']}").json()["protocol"] == saved["protocol"]
    # The template is gone: a new run naming it is 404 and starts nothing.
    before = stored(app_client)
    r = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol_id": saved["id"]})
    assert r.status_code == 404 and f"protocol {saved['id']}" in r.json()["detail"], r.text
    assert stored(app_client) == before


def test_a_template_the_rig_cannot_run_is_saved_but_refused_at_the_run(app_client: Any) -> None:
    """Templates are checked against their fields' bounds only; the rig's own limits are checked when a run starts."""
    s = sample(app_client, "limits", length_um=50.0)
    limit_uN = app_client.get("/api/rig").json()["rig"]["limits"]["force_max_uN"]
    saved = _save(app_client, "too strong for the twin", step(preload_uN=0.0, step_uN=limit_uN + 1))
    r = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol_id": saved["id"]})
    assert r.status_code == 422 and locs(r) == [["body", "protocol", "step_uN"]], r.text
    assert app_client.get("/api/runs").json() == []
