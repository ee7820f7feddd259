"""Bad requests get a 4xx a person can act on and change nothing stored; sample queries over a real server."""

from __future__ import annotations

import sqlite3
from typing import Any

import httpx

from conftest import ServerProcess, wait_status

TABLES = ("samples", "protocols", "runs", "run_chunks", "run_events")


def _counts(srv: ServerProcess) -> dict[str, int]:
    con = sqlite3.connect(f"file:{srv.data_dir / 'fibril.sqlite'}?mode=ro", uri=True)
    try:
        return {t: con.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in TABLES}
    finally:
        con.close()


def _stored(srv: ServerProcess, c: httpx.Client) -> tuple[Any, Any, dict[str, int]]:
    return c.get("/api/samples").json(), c.get("/api/runs").json(), _counts(srv)


def _sample(c: httpx.Client, **fields: Any) -> dict[str, Any]:
    r = c.post("/api/samples", json=fields)
    assert r.status_code == 201, r.text
    return r.json()  # type: ignore[no-any-return]


def _locs(r: httpx.Response) -> list[list[Any]]:
    return [e["loc"] for e in r.json()["detail"]]


def _step(**kw: Any) -> dict[str, Any]:
    return {"kind": "step", "preload_uN": 0.2, "step_uN": 0.5, "step_at_s": 0.5, "duration_s": 1.5, **kw}


def test_bad_requests_answer_4xx_and_change_nothing(server: ServerProcess) -> None:
    with server.client() as c:
        a = _sample(c, label="fibril A", length_um=40.0)
        nolen = _sample(c, label="fibril without length")
        before = _stored(server, c)

        r = c.post("/api/runs", json={"sample_id": 9999, "protocol": _step()})
        assert r.status_code == 404 and "9999" in r.json()["detail"]
        assert c.get("/api/samples/9999").status_code == 404
        assert c.get("/api/runs/9999").status_code == 404
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol_id": 777})
        assert r.status_code == 404 and "777" in r.json()["detail"]

        # A field out of its bounds, and one of the wrong type: 422 naming the field.
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(duration_s=-1)})
        assert r.status_code == 422 and any(loc[-1] == "duration_s" for loc in _locs(r)), r.text
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(step_uN="a lot")})
        assert r.status_code == 422 and any(loc[-1] == "step_uN" for loc in _locs(r)), r.text
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": {"kind": "bend"}})
        assert r.status_code == 422 and any("protocol" in loc for loc in _locs(r)), r.text

        r = c.post("/api/runs", json={"sample_id": nolen["id"], "protocol": _step()})
        assert r.status_code == 422 and "length_um" in r.text, r.text
        assert _locs(r) == [["body", "sample_id"]]

        # 60 Hz at a 1 ms loop is fewer than 20 ticks per cycle; 50 Hz is the most it samples.
        dma = {"kind": "dma", "mean_uN": 1.0, "amplitude_uN": 0.2, "frequencies_hz": [5.0, 60.0], "cycles": 4}
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": dma})
        assert r.status_code == 422 and _locs(r) == [["body", "protocol", "frequencies_hz", 1]], r.text
        assert "50 Hz" in r.text

        # The twin's sensor reads up to 20 µN.
        limit_uN = c.get("/api/rig").json()["rig"]["limits"]["force_max_uN"]
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(preload_uN=0.0, step_uN=limit_uN + 1)})
        assert r.status_code == 422 and _locs(r) == [["body", "protocol", "step_uN"]], r.text
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(force_limit_uN=limit_uN * 1.5)})
        assert r.status_code == 422 and _locs(r) == [["body", "protocol", "force_limit_uN"]], r.text

        r = c.post("/api/runs", content=b'{"sample_id": 1, "protocol": {"kind": "st', headers={"content-type": "application/json"})
        assert r.status_code == 422 and r.json()["detail"][0]["type"] == "json_invalid", r.text
        r = c.post("/api/samples", content=b"label=x", headers={"content-type": "application/json"})
        assert r.status_code == 422
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(), "controller": {"kind": "pid"}})
        assert r.status_code == 422 and any("kind" in loc for loc in _locs(r)), r.text
        no_law = {"kind": "fb", "gains": {"kp_m_per_n": 0, "ki_m_per_n_s": 0}}
        r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(), "controller": no_law})
        assert r.status_code == 422 and _locs(r) == [["body", "controller"]] and "no control law" in r.text, r.text
        r = c.post("/api/samples", json={"label": "fibril A"})
        assert r.status_code == 409

        # A nominal model within the fields' bounds whose filters the loop cannot run: a cantilever
        # of 1000 N/m puts the MEC estimator's poles outside the unit circle; a vanishing mass leaves
        # the feed-forward without finite coefficients. Both refused before anything is stored.
        for nominal, word in (({"kc_n_per_m": 1000.0}, "unstable"), ({"mf_kg": 5e-324}, "not finite")):
            r = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(),
                                          "controller": {"kind": "2dof-mec", "nominal": nominal}})
            assert r.status_code == 422 and _locs(r) == [["body", "controller", "nominal"]], r.text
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
            assert r.status_code == 422 and _locs(r) == [["body", "protocol", field]], r.text
            r = c.post("/api/queue", json={"items": [{"sample_id": a["id"], "protocol": protocol}]})
            assert r.status_code == 422 and _locs(r) == [["body", "items", 0, "protocol", field]], r.text

        assert _stored(server, c) == before
        assert c.get("/api/queue").json() == []

        # The same on a sample with a diameter: the filters are refused before the loop's stability check for it.
        diam = _sample(c, label="fibril with a diameter", length_um=40.0, diameter_nm=200.0)
        before = _stored(server, c)
        r = c.post("/api/runs", json={"sample_id": diam["id"], "protocol": _step(),
                                      "controller": {"kind": "2dof-mec", "nominal": {"mf_kg": 5e-324}}})
        assert r.status_code == 422 and _locs(r) == [["body", "controller", "nominal"]], r.text
        assert _stored(server, c) == before
        health = c.get("/api/health").json()
        assert health["loop_alive"] is True and c.get("/api/rig").json()["rig"]["state"] == "idle"


def test_second_run_while_one_runs_is_409(server: ServerProcess) -> None:
    with server.client() as c:
        a = _sample(c, label="fibril A", length_um=40.0)
        b = _sample(c, label="fibril B", length_um=60.0)
        first = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step()})
        assert first.status_code == 201
        run_id = first.json()["id"]
        wait_status(c, run_id, {"running"}, timeout=10)
        for sample in (a, b):
            r = c.post("/api/runs", json={"sample_id": sample["id"], "protocol": _step()})
            assert r.status_code == 409 and str(run_id) in r.json()["detail"], r.text
        run = wait_status(c, run_id, {"completed", "failed", "aborted"})
        assert run["status"] == "completed"
        assert [r["id"] for r in c.get("/api/runs").json()] == [run_id]
        counts = _counts(server)
        assert counts["runs"] == 1
        assert counts["run_events"] == len(c.get(f"/api/runs/{run_id}").json()["events"])
        # The rig is free again.
        again = c.post("/api/runs", json={"sample_id": b["id"], "protocol": _step(duration_s=0.6)})
        assert again.status_code == 201
        assert wait_status(c, again.json()["id"], {"completed", "failed", "aborted"})["status"] == "completed"


def test_sample_queries_and_their_runs(server: ServerProcess) -> None:
    with server.client() as c:
        a = _sample(c, label="MTT-2024-01", species="mouse", tissue="tail tendon", diameter_nm=150, length_um=40)
        b = _sample(c, label="RAT-achilles-7", species="rat", tissue="Achilles tendon", diameter_nm=300, length_um=55)
        d = _sample(c, label="mtt-2024-02", species="Mouse", tissue="skin", diameter_nm=250)

        def ids(**params: Any) -> list[int]:
            r = c.get("/api/samples", params=params)
            assert r.status_code == 200, r.text
            return [s["id"] for s in r.json()]

        assert ids() == [a["id"], b["id"], d["id"]]
        assert ids(label="mtt-2024") == [a["id"], d["id"]]  # substring, any case
        assert ids(label="achilles") == [b["id"]]
        assert ids(label="nothing like it") == []
        assert ids(species="mouse") == [a["id"], d["id"]]
        assert ids(tissue="achilles tendon") == [b["id"]]
        assert ids(diameter_min_nm=200) == [b["id"], d["id"]]
        assert ids(diameter_min_nm=140, diameter_max_nm=260) == [a["id"], d["id"]]
        assert ids(diameter_max_nm=149) == []
        assert ids(label="%") == []  # a wildcard character is matched literally
        assert c.get("/api/samples", params={"has_run_kind": "bend"}).status_code == 422

        run = c.post("/api/runs", json={"sample_id": a["id"], "protocol": _step(duration_s=1.0)}).json()
        run = wait_status(c, run["id"], {"completed", "failed", "aborted"})
        assert run["status"] == "completed"
        creep = {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.2, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 0.5}
        run2 = c.post("/api/runs", json={"sample_id": b["id"], "protocol": creep}).json()
        run2 = wait_status(c, run2["id"], {"completed", "failed", "aborted"})
        assert run2["status"] == "completed"

        assert ids(has_run_kind="step") == [a["id"]]
        assert ids(has_run_kind="creep") == [b["id"]]
        assert ids(has_run_kind="dma") == []
        assert ids(has_run_kind="step", species="rat") == []
        assert [s["run_count"] for s in c.get("/api/samples").json()] == [1, 1, 0]

        detail = c.get(f"/api/samples/{a['id']}").json()
        assert [r["id"] for r in detail["runs"]] == [run["id"]]
        summary = detail["runs"][0]
        assert summary["kind"] == "step" and summary["status"] == "completed" and summary["stored_ticks"] == 1000
        step = run["results"]["analysis"]["metrics"]
        assert summary["key_results"]["rise_time_s"] == step["rise_time_s"]
        assert summary["key_results"]["overshoot_uN"] == step["overshoot_n"] * 1e6  # raw, against the command
        assert summary["key_results"]["settling_time_s"] == step["settling_time_s"]
        assert summary["key_results"]["settling_band_uN"] == step["settling_band_n"] * 1e6
        assert summary["key_results"]["smoothed_overshoot_uN"] == step["smoothed"]["overshoot_n"] * 1e6
        assert summary["key_results"]["max_force_uN"] == run["results"]["max_force_n"] * 1e6
        detail_b = c.get(f"/api/samples/{b['id']}").json()
        assert detail_b["runs"][0]["key_results"]["hold_force_mean_uN"] == run2["results"]["analysis"]["hold_force_mean_n"] * 1e6
        assert c.get(f"/api/samples/{d['id']}").json()["runs"] == []
        # Runs filter by sample and kind too.
        assert [r["id"] for r in c.get("/api/runs", params={"sample_id": b["id"]}).json()] == [run2["id"]]
        assert [r["id"] for r in c.get("/api/runs", params={"kind": "step", "status": "completed"}).json()] == [run["id"]]
