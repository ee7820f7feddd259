"""/api/runs in process (`app_client`): what starts, what is refused (and stores nothing), abort, analyze, lists."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from api_util import FINISHED, locs, sample, step, stored
from conftest import in_process_settings, wait_status


def _step(**kw: Any) -> dict[str, Any]:
    return {"kind": "step", "preload_uN": 0.2, "step_uN": 0.5, "step_at_s": 0.5, "duration_s": 1.5, **kw}


def _stored(c: Any) -> tuple[Any, Any, dict[str, int]]:
    return c.get("/api/samples").json(), c.get("/api/runs").json(), stored(c)


def test_bad_requests_answer_4xx_and_change_nothing(app_client: Any) -> None:
    c = app_client
    a = sample(c, "fibril A", length_um=40.0)
    nolen = sample(c, "fibril without length")
    before = _stored(c)

    r = c.post("/api/runs", json={"sample_id": 9999, "protocol": _step()})
    assert r.status_code == 404 and "9999" in r.json()["detail"]
    assert c.get("/api/samples/9999").status_code == 404
    assert c.get("/api/runs/9999").status_code == 404
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol_id": 777})
    assert r.status_code == 404 and "777" in r.json()["detail"]

    # A field out of its bounds, and one of the wrong type: 422 naming the field.
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(duration_s=-1)})
    assert r.status_code == 422 and any(loc[-1] == "duration_s" for loc in locs(r)), r.text
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(step_uN="a lot")})
    assert r.status_code == 422 and any(loc[-1] == "step_uN" for loc in locs(r)), r.text
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": {"kind": "bend"}})
    assert r.status_code == 422 and any("protocol" in loc for loc in locs(r)), r.text

    r = c.post("/api/runs", json={"sample_id": nolen["id"], "protocol": _step()})
    assert r.status_code == 422 and "length_um" in r.text, r.text
    assert locs(r) == [["body", "sample_id"]]

    # 60 Hz at a 1 ms loop is fewer than 20 ticks per cycle; 50 Hz is the most it samples.
    dma = {"kind": "dma", "mean_uN": 1.0, "amplitude_uN": 0.2, "frequencies_hz": [5.0, 60.0], "cycles": 4}
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": dma})
    assert r.status_code == 422 and locs(r) == [["body", "protocol", "frequencies_hz", 1]], r.text
    assert "50 Hz" in r.text

    # The twin's sensor reads up to 20 µN.
    limit_uN = c.get("/api/rig").json()["rig"]["limits"]["force_max_uN"]
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(preload_uN=0.0, step_uN=limit_uN + 1)})
    assert r.status_code == 422 and locs(r) == [["body", "protocol", "step_uN"]], r.text
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(force_limit_uN=limit_uN * 1.5)})
    assert r.status_code == 422 and locs(r) == [["body", "protocol", "force_limit_uN"]], r.text

    r = c.post("/api/runs", content=b'{"sample_id": 1, "protocol": {"kind": "st', headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["type"] == "json_invalid", r.text
    r = c.post("/api/samples", content=b"label=x", headers={"content-type": "application/json"})
    assert r.status_code == 422
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(), "controller": {"kind": "pid"}})
    assert r.status_code == 422 and any("kind" in loc for loc in locs(r)), r.text
    no_law = {"kind": "fb", "gains": {"kp_m_per_n": 0, "ki_m_per_n_s": 0}}
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(), "controller": no_law})
    assert r.status_code == 422 and locs(r) == [["body", "controller"]] and "no control law" in r.text, r.text
    r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(), "colour": "red"})
    assert r.status_code == 422 and locs(r) == [["body", "colour"]], r.text
    r = c.post("/api/samples", json={"label": "fibril A"})
    assert r.status_code == 409

    # A nominal model within the fields' bounds whose filters the loop cannot run: a cantilever
    # of 1000 N/m puts the MEC estimator's poles outside the unit circle; a vanishing mass leaves
    # the feed-forward without finite coefficients. Both refused before anything is stored.
    for nominal, word in (({"kc_n_per_m": 1000.0}, "unstable"), ({"mf_kg": 5e-324}, "not finite")):
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(),
                                      "controller": {"kind": "2dof-mec", "nominal": nominal}})
        assert r.status_code == 422 and locs(r) == [["body", "controller", "nominal"]], r.text
        assert word in r.json()["detail"][0]["msg"], r.text
    # Phases too short for the loop to run or the analysis to measure (10 ticks at the least), and
    # a rate that is zero once in newtons: 422 naming the field, for runs and for queues alike.
    short = (
        ({"kind": "creep", "hold_s": 0.5, "preload_s": 0.2, "recovery_s": 0.0005}, "recovery_s"),
        ({"kind": "creep", "preload_s": 0, "ramp_s": 0, "hold_s": 5e-324}, "hold_s"),
        ({"kind": "ramp", "start_uN": 0, "preload_s": 0, "rate_uN_per_s": 1000, "end_uN": 0.001}, "rate_uN_per_s"),
        ({"kind": "ramp", "start_uN": 0, "preload_s": 0, "rate_uN_per_s": 5e-324, "end_uN": 5e-324}, "rate_uN_per_s"),
    )
    for protocol, field in short:
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": protocol})
        assert r.status_code == 422 and locs(r) == [["body", "protocol", field]], r.text
        r = c.post("/api/queue", json={"items": [{"sample_id": a["id"], "protocol": protocol}]})
        assert r.status_code == 422 and locs(r) == [["body", "items", 0, "protocol", field]], r.text

    assert _stored(c) == before
    assert c.get("/api/queue").json() == []

    # The same on a sample with a diameter: the filters are refused before the loop's stability check for it.
    diam = sample(c, "fibril with a diameter", length_um=40.0, diameter_nm=200.0)
    before = _stored(c)
    r = c.post("/api/runs", json={"sample_id": diam["id"], "protocol": _step(),
                                  "controller": {"kind": "2dof-mec", "nominal": {"mf_kg": 5e-324}}})
    assert r.status_code == 422 and locs(r) == [["body", "controller", "nominal"]], r.text
    assert _stored(c) == before
    health = c.get("/api/health").json()
    assert health["loop_alive"] is True and c.get("/api/rig").json()["rig"]["state"] == "idle"


def _json_with_nonfinite(doc: Any) -> bytes:
    """JSON with NaN/Infinity tokens where the document holds non-finite floats (what a careless client sends)."""
    return json.dumps(doc, allow_nan=True).encode()


def test_bad_runs_name_the_field(db_app_client: Any) -> None:
    c = db_app_client
    sid = sample(c, "robust-base", length_um=50.0, diameter_nm=200.0)["id"]
    cases: list[tuple[dict[str, Any], int, list[object], str]] = [
        ({"sample_id": sid, "protocol": step(), "controller": {"gains": {"kp_m_per_n": float("nan")}}}, 422,
         ["body", "controller", "gains", "kp_m_per_n"], "finite number"),
        ({"sample_id": sid, "protocol": step(), "controller": {"nominal": {"kc_n_per_m": float("inf")}}}, 422,
         ["body", "controller", "nominal", "kc_n_per_m"], "finite number"),
        ({"sample_id": sid, "protocol": {"kind": "dma", "mean_uN": 1, "amplitude_uN": 0.2, "frequencies_hz": [2, 100],
                                          "cycles": 4, "preload_s": 0}}, 422,
         ["body", "protocol", "frequencies_hz", 1], "fewer than 20 ticks per cycle"),
        ({"sample_id": sid, "protocol": step(step_uN=5000)}, 422, ["body", "protocol", "step", "step_uN"], "less than or equal"),
        ({"sample_id": sid, "protocol": step(preload_uN=-0.1)}, 422, ["body", "protocol", "step", "preload_uN"], "greater than"),
        ({"sample_id": 2**40, "protocol": step()}, 422, ["body", "sample_id"], "2147483647"),
        ({"sample_id": sid}, 422, ["body", "protocol"], "protocol_id"),
    ]
    for body, status, loc, text in cases:
        r = c.post("/api/runs", content=_json_with_nonfinite(body), headers={"content-type": "application/json"})
        assert r.status_code == status, (body, r.text)
        errors = r.json()["detail"]
        assert any(e["loc"] == loc and text in e["msg"] for e in errors), (loc, errors)
    assert c.get("/api/runs").json() == [], "no run was created"
    assert stored(c)["runs"] == 0


def test_second_run_while_one_runs_is_409(app_client: Any) -> None:
    c = app_client
    a = sample(c, "fibril A", length_um=40.0)
    b = sample(c, "fibril B", length_um=60.0)
    first = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step()})
    assert first.status_code == 201
    run_id = first.json()["id"]
    wait_status(c, run_id, {"running"}, timeout=10)
    for s in (a, b):
        r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": _step()})
        assert r.status_code == 409 and str(run_id) in r.json()["detail"], r.text
    run = wait_status(c, run_id, {"completed", "failed", "aborted"})
    assert run["status"] == "completed"
    assert [r["id"] for r in c.get("/api/runs").json()] == [run_id]
    counts = stored(c)
    assert counts["runs"] == 1
    assert counts["run_events"] == len(c.get(f"/api/runs/{run_id}").json()["events"])
    # The rig is free again.
    again = c.post("/api/runs", json={"sample_id": b["id"], "protocol": _step(duration_s=0.6)})
    assert again.status_code == 201
    assert wait_status(c, again.json()["id"], {"completed", "failed", "aborted"})["status"] == "completed"


def test_a_run_answers_with_its_snapshots_and_is_read_back_the_same(app_client: Any) -> None:
    s = sample(app_client, "snap", length_um=45.0, diameter_nm=210.0)
    proto = step(strain_limit_pct=20.0)
    r = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": proto, "controller": {"kind": "2dof"}})
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["status"] in ("pending", "running") and run["sample_id"] == s["id"]
    assert run["kind"] == "step" and run["controller_kind"] == "2dof" and run["controller"]["kind"] == "2dof"
    assert {k: run["protocol"][k] for k in proto} == proto
    assert run["sample"]["length_m"] == pytest.approx(45e-6) and run["sample"]["label"] == "snap"
    approach = run["rig"]["approach"]["ticks"]  # the gentle start's ramp from the force at rest comes first
    assert run["expected_ticks"] == round(proto["duration_s"] / run["period_s"]) + approach
    done = wait_status(app_client, run["id"], FINISHED)
    assert done["status"] == "completed"
    # The run keeps the sample as it was at the start, whatever the sample becomes later.
    assert app_client.patch(f"/api/samples/{s['id']}", json={"length_um": 90.0, "label": "renamed"}).status_code == 200
    after = app_client.get(f"/api/runs/{run['id']}").json()
    assert after["sample"]["length_m"] == pytest.approx(45e-6) and after["sample"]["label"] == "snap"
    assert after["protocol"] == done["protocol"] and after["sample_id"] == s["id"]


def test_abort_and_analyze_refuse_unknown_and_unfitting_runs(app_client: Any) -> None:
    c = app_client
    s = sample(c, "abort", length_um=50.0)
    for path in ("/api/runs/4242/abort", "/api/runs/4242/analyze", "/api/runs/4242/data"):
        r = c.request("GET" if path.endswith("data") else "POST", path)
        assert r.status_code == 404 and "4242" in r.json()["detail"], (path, r.text)

    run = c.post("/api/runs", json={"sample_id": s["id"], "protocol": step(duration_s=20.0)}).json()
    wait_status(c, run["id"], {"running"}, timeout=10)
    r = c.post(f"/api/runs/{run['id']}/analyze")
    assert r.status_code == 409 and "running" in r.json()["detail"], r.text
    r = c.post(f"/api/runs/{run['id']}/abort")
    assert r.status_code == 200 and r.json()["status"] == "aborted", r.text
    assert c.get(f"/api/runs/{run['id']}").json()["status"] == "aborted"
    # An ended run cannot be aborted again: 409, and it stays as it ended.
    ended = c.get(f"/api/runs/{run['id']}").json()
    r = c.post(f"/api/runs/{run['id']}/abort")
    assert r.status_code == 409 and "not running" in r.json()["detail"], r.text
    again = c.get(f"/api/runs/{run['id']}").json()
    assert (again["status"], again["ended_at"], again["stored_ticks"]) == (ended["status"], ended["ended_at"],
                                                                          ended["stored_ticks"])
    # Once ended it can be analysed; the analysis is recorded as an event.
    r = c.post(f"/api/runs/{run['id']}/analyze")
    assert r.status_code == 200, r.text
    assert "analysis" in r.json()["results"]
    assert [e["kind"] for e in c.get(f"/api/runs/{run['id']}").json()["events"]].count("analyzed") == 1


def test_the_answer_to_analyze_carries_the_event_it_recorded(app_client: Any) -> None:
    s = sample(app_client, "reanalysed", length_um=50.0)
    run = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step()}).json()
    assert wait_status(app_client, run["id"], FINISHED)["status"] == "completed"
    answer = app_client.post(f"/api/runs/{run['id']}/analyze").json()
    read_back = app_client.get(f"/api/runs/{run['id']}").json()
    assert [e["kind"] for e in read_back["events"]].count("analyzed") == 1
    assert answer["events"] == read_back["events"]


@pytest.mark.parametrize("params, name", [
    ({"sample_id": 0}, "sample_id"), ({"sample_id": "first"}, "sample_id"), ({"kind": "bend"}, "kind"),
    ({"status": "done"}, "status"), ({"limit": 0}, "limit"), ({"limit": 1001}, "limit"), ({"offset": -1}, "offset"),
])
def test_a_bad_run_filter_is_422_naming_the_query_parameter(app_client: Any, params: dict[str, Any], name: str) -> None:
    r = app_client.get("/api/runs", params=params)
    assert r.status_code == 422 and locs(r) == [["query", name]], r.text


def test_runs_are_listed_newest_first_and_paged(app_client: Any) -> None:
    s = sample(app_client, "list", length_um=50.0)
    ids = []
    for _ in range(3):
        run = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step(duration_s=0.3, step_at_s=0.1)})
        assert run.status_code == 201, run.text
        ids.append(wait_status(app_client, run.json()["id"], FINISHED)["id"])
    newest_first = ids[::-1]
    assert [r["id"] for r in app_client.get("/api/runs").json()] == newest_first
    assert [r["id"] for r in app_client.get("/api/runs", params={"limit": 2}).json()] == newest_first[:2]
    assert [r["id"] for r in app_client.get("/api/runs", params={"limit": 2, "offset": 2}).json()] == newest_first[2:]
    assert app_client.get("/api/runs", params={"status": "aborted"}).json() == []
    assert app_client.get("/api/runs", params={"sample_id": s["id"] + 1}).json() == []


def test_a_bad_export_format_is_422_naming_it(app_client: Any) -> None:
    r = app_client.get("/api/runs/1/data", params={"format": "xlsx"})
    assert r.status_code == 422 and locs(r) == [["query", "format"]], r.text


@pytest.fixture
def realistic_client(tmp_path: Path) -> Iterator[Any]:
    """A console in process on the realistic twin (its fibril is much stiffer than the paper's nominal)."""
    from fastapi.testclient import TestClient

    from app.api import create_app

    with TestClient(create_app(in_process_settings(tmp_path / "data", twin_model="realistic"))) as client:
        yield client


def test_a_controller_known_to_go_unstable_on_the_sample_is_refused(realistic_client: Any) -> None:
    c = realistic_client
    sid = sample(c, "U-1", species="mouse", tissue="tail tendon", diameter_nm=200, length_um=50)["id"]
    proto = {"kind": "step", "duration_s": 1.0, "step_at_s": 0.5}
    # The MEC goes unstable once the fibril is a few times stiffer than its nominal (controller/stability.py):
    # a 0.002 N/m nominal against 0.019–0.57 N/m for this fibril. (Its filters on their own are
    # stable, |z| ≤ 0.89: it is the loop around this fibril that is not.)
    soft = {"kind": "2dof-mec", "nominal": {"kf_n_per_m": 0.002, "df_ns_per_m": 0.005, "mf_kg": 1e-5}}
    r = c.post("/api/runs", json={"sample_id": sid, "protocol": proto, "controller": soft})
    assert r.status_code == 422
    detail = r.json()["detail"][0]
    assert detail["loc"] == ["body", "controller"] and "unstable" in detail["msg"]
    assert c.get("/api/runs").json() == []
    # The MEC with the paper's nominal is stable here but predicted to overshoot a step by far more than 10 %.
    r = c.post("/api/runs", json={"sample_id": sid, "protocol": proto, "controller": {"kind": "2dof-mec"}})
    assert r.status_code == 422 and "overshoot" in r.json()["detail"][0]["msg"] and "auto" in r.json()["detail"][0]["msg"]
    assert stored(c)["runs"] == 0
    # FB only (which uses no nominal) is fine with it, and so is the robust default.
    for ok in ({**soft, "kind": "fb"}, {"kind": "auto"}):
        r = c.post("/api/runs", json={"sample_id": sid, "protocol": proto, "controller": ok})
        assert r.status_code == 201, r.text
        wait_status(c, r.json()["id"], {"completed"})


def test_a_run_naming_both_a_protocol_and_a_protocol_id_is_refused(app_client: Any) -> None:
    s = sample(app_client, "ambiguous", length_um=50.0)
    # Even with a protocol_id that exists: the request is ambiguous, so nothing starts.
    saved = app_client.post("/api/protocols", json={"name": "saved", "protocol": step()}).json()
    before = stored(app_client)
    for protocol_id in (777, saved["id"]):
        r = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step(), "protocol_id": protocol_id})
        assert r.status_code == 422 and ["body", "protocol_id"] in locs(r), r.text
    assert stored(app_client) == before


def test_a_damaged_chunk_is_a_500_that_names_the_run_and_the_chunk_and_logs_one_line(
        app_client: Any, caplog: pytest.LogCaptureFixture) -> None:
    from sqlalchemy import select, update

    from app.storage.models import RunChunk

    s = sample(app_client, "damaged", length_um=50.0)
    run = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step()}).json()
    assert wait_status(app_client, run["id"], FINISHED)["status"] == "completed"
    sessions = app_client.app.state.console.sessions
    with sessions() as ses:
        first = ses.scalars(select(RunChunk.id).where(RunChunk.run_id == run["id"]).order_by(RunChunk.seq0)).first()
        ses.execute(update(RunChunk).where(RunChunk.id == first).values(data=b"\x00 not a chunk"))
        ses.commit()
    caplog.set_level("ERROR", logger="app.runs.data")
    for fmt in ("json", "csv"):
        r = app_client.get(f"/api/runs/{run['id']}/data", params={"format": fmt})
        assert r.status_code == 500, r.text
        detail = r.json()["detail"]
        assert f"run {run['id']}: chunk at tick 0 (ticks 0–" in detail and "cannot be read" in detail and "backup" in detail
    r = app_client.post(f"/api/runs/{run['id']}/analyze")
    assert r.status_code == 500 and f"run {run['id']}: chunk at tick 0" in r.json()["detail"]
    lines = [rec for rec in caplog.records if "stored data damaged" in rec.message]
    assert len(lines) == 3 and all("\n" not in rec.getMessage() for rec in lines)  # one line per request
    assert app_client.get(f"/api/runs/{run['id']}").status_code == 200  # the run's own record still reads
