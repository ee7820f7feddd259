"""The rig's operations between runs, the gentle start and hold/resume, in-process on the realistic twin.

FastAPI's TestClient on a whole console (loop thread, SQLite file), so the twin's true state can be
read beside what the console measures: the truth of find slack comes from the twin's plant (its
slack position and rest length, hardware/sim/fibril_plant.py), never from the console's figures.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.api import create_app
from app.loop import COL
from app.protocols import protocol_adapter
from app.runs.manager import read_rows
from tests.conftest import in_process_settings

FINISHED = {"completed", "aborted", "failed", "interrupted"}
STEP_TO_05 = {"kind": "step", "preload_uN": 0.1, "step_uN": 0.4, "step_at_s": 0.3, "duration_s": 1.0}
"""Ends with the fibril held at 0.5 µN."""


@pytest.fixture
def realistic(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(in_process_settings(tmp_path / "data", twin_model="realistic"))) as client:
        yield client


def _sample(c: TestClient, label: str, diameter_nm: float = 200, length_um: float = 50) -> int:
    r = c.post("/api/samples", json={"label": label, "diameter_nm": diameter_nm, "length_um": length_um})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _run(c: TestClient, sid: int, protocol: dict[str, Any], timeout: float = 30.0) -> dict[str, Any]:
    r = c.post("/api/runs", json={"sample_id": sid, "protocol": protocol})
    assert r.status_code == 201, r.text
    return _finished(c, int(r.json()["id"]), timeout)


def _finished(c: TestClient, run_id: int, timeout: float = 30.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run = c.get(f"/api/runs/{run_id}").json()
        if run["status"] in FINISHED:
            return run  # type: ignore[no-any-return]
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} still {run['status']}")


def _op(c: TestClient, timeout: float = 60.0) -> dict[str, Any]:
    """The latest rig operation once it has ended and the rig is idle again."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rig = c.get("/api/rig").json()["rig"]
        op = rig["operation"]
        if op is not None and op["status"] != "running" and rig["state"] == "idle":
            return op  # type: ignore[no-any-return]
        time.sleep(0.02)
    raise AssertionError(f"operation still {rig['operation']} ({rig['state']})")


def _forces(c: TestClient, n: int = 100) -> list[float]:
    """The force at rest as the rig read-out shows it, every 10 ms [µN]."""
    out = []
    for _ in range(n):
        out.append(c.get("/api/rig").json()["rig"]["force_uN"])
        time.sleep(0.01)
    return out


def test_after_a_step_unload_tare_and_find_slack_leave_the_fibril_unloaded_zeroed_and_referenced(
        realistic: TestClient) -> None:
    c = realistic
    console = c.app.state.console  # type: ignore[attr-defined]
    sigma_uN = console.rig.params.sensors.force_noise_n * 1e6  # the twin's force noise (3 nN)
    sid = _sample(c, "F-200")
    step = _run(c, sid, STEP_TO_05)
    assert step["status"] == "completed", step["failure_reason"]
    loaded = statistics.mean(_forces(c, 20))
    assert abs(loaded - 0.5) < 0.05, loaded  # the step leaves the fibril loaded

    r = c.post("/api/rig/unload", json={})
    assert r.status_code == 202, r.text
    op = _op(c)
    assert op["op"] == "unload" and op["status"] == "done", op
    after = _forces(c)
    assert abs(statistics.mean(after)) < 3 * sigma_uN, statistics.mean(after)
    assert c.get("/api/rig").json()["rig"]["state"] == "idle"

    r = c.post("/api/rig/tare", json={"n_ticks": 500})
    assert r.status_code == 202, r.text
    tare = c.get("/api/rig").json()["rig"]["tare"]
    assert tare is not None and tare["n_ticks"] == 500 and tare["at"]
    zeroed = _forces(c)
    mean, sd = statistics.mean(zeroed), statistics.stdev(zeroed)
    assert abs(mean) < 3 * sd / math.sqrt(len(zeroed)) + 0.5 * sigma_uN, (mean, sd)
    with console.sessions() as s:
        from app.storage.models import RigEvent
        assert [e.kind for e in s.query(RigEvent).all()] == ["tare"]

    # Where the sample's 50 µm were measured: at mounting, where the step run started.
    started = next(e for e in step["events"] if e["kind"] == "started")
    mounted_um = started["data"]["x_p0_m"] * 1e6
    r = c.post(f"/api/samples/{sid}/find-slack", json={"length_at_um": mounted_um})
    assert r.status_code == 202, r.text
    op = _op(c, timeout=60)
    assert op["status"] == "done", op
    plant = console.rig.plant
    true_slack_um = (plant.s0 + plant.length_m * plant.rest_strain) * 1e6
    true_length_um = plant.length_m * (1 + plant.rest_strain) * 1e6
    s = c.get(f"/api/samples/{sid}").json()
    assert abs(s["slack_x_p_um"] - true_slack_um) < 0.5, (s["slack_x_p_um"], true_slack_um)
    assert abs(s["slack_length_um"] - true_length_um) < 0.5, (s["slack_length_um"], true_length_um)
    assert 0 < s["slack_uncertainty_um"] < 0.5
    # Never before the slack by more than the noise: the quiet end is where the fibril may just carry force.
    assert s["slack_x_p_um"] - true_slack_um > -0.05

    # The next run on the sample measures strain from that reference and says so.
    nxt = _run(c, sid, {"kind": "step", "preload_uN": 0.1, "step_uN": 0.1, "step_at_s": 0.2, "duration_s": 0.4})
    ref = nxt["rig"]["strain_reference"]
    assert ref["kind"] == "slack" and ref["slack_x_p_m"] == pytest.approx(s["slack_x_p_um"] * 1e-6)
    assert nxt["rig"]["tare"]["offset_n"] == pytest.approx(tare["offset_uN"] * 1e-6)
    rows = read_rows(console.sessions, nxt["id"])
    kc = nxt["rig"]["calibration_in_use"]["kc_n_per_m"]
    x, f = rows[0, COL["x_p_m"]], rows[0, COL["f_n"]]
    assert rows[0, COL["strain"]] == pytest.approx((x - f / kc - ref["slack_x_p_m"]) / ref["length_m"], rel=1e-9)


def test_rig_operations_are_refused_while_a_run_holds_the_rig_and_bad_input_changes_nothing(
        realistic: TestClient) -> None:
    c = realistic
    sid = _sample(c, "F-busy")
    creep = {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.5, "hold_uN": 0.3, "ramp_s": 0.2, "hold_s": 2.0}
    run_id = c.post("/api/runs", json={"sample_id": sid, "protocol": creep}).json()["id"]
    for path, body in [("/api/rig/jog", {"dx_um": 1}), ("/api/rig/unload", {}), ("/api/rig/return", {}),
                       ("/api/rig/tare", {}), (f"/api/samples/{sid}/find-slack", {})]:
        r = c.post(path, json=body)
        assert r.status_code == 409, (path, r.text)
        assert f"run {run_id} holds the rig" in r.text, r.text
    for body in [{"dx_um": 1, "to_um": 5}, {}, {"dx_um": 1e6}, {"dx_um": 1, "speed_um_per_s": 0}]:
        r = c.post("/api/rig/jog", json=body)
        assert r.status_code == 422, (body, r.text)
    assert c.post("/api/rig/tare", json={"n_ticks": 3}).status_code == 422
    assert c.post("/api/rig/unload", json={"force_uN": -1}).status_code == 422
    assert c.get("/api/rig").json()["rig"]["operation"] is None  # nothing was sent to the loop
    _finished(c, run_id)


def test_jog_stops_at_the_travel_limit_and_tare_refuses_a_loaded_fibril(realistic: TestClient) -> None:
    c = realistic
    r = c.post("/api/rig/jog", json={"to_um": -50, "speed_um_per_s": 50})
    assert r.status_code == 202, r.text
    op = _op(c)
    assert op["status"] == "done" and op["result"]["clamped"] is True, op
    assert "travel limit" in op["reason"]
    assert c.get("/api/rig").json()["rig"]["x_p_um"] == pytest.approx(0.0, abs=0.01)
    r = c.post("/api/rig/jog", json={"dx_um": 0.1})
    assert r.status_code == 202
    assert _op(c)["result"]["x_p_um"] == pytest.approx(0.1, abs=1e-3)

    sid = _sample(c, "F-loaded")
    assert _run(c, sid, STEP_TO_05)["status"] == "completed"
    r = c.post("/api/rig/tare", json={})
    assert r.status_code == 409, r.text
    assert "looks loaded" in r.text and "unload" in r.text
    assert c.get("/api/rig").json()["rig"]["tare"] is None  # no offset taken


def test_a_creep_started_loaded_above_its_preload_ramps_down_and_completes_without_a_rupture(
        realistic: TestClient) -> None:
    c = realistic
    console = c.app.state.console  # type: ignore[attr-defined]
    sid = _sample(c, "F-300", diameter_nm=300)
    assert _run(c, sid, {"kind": "step", "preload_uN": 0.5, "step_uN": 1.9, "step_at_s": 0.3,
                         "duration_s": 0.8})["status"] == "completed"
    f0 = statistics.mean(_forces(c, 10))
    assert abs(f0 - 2.4) < 0.1, f0  # left loaded at 2.4 µN, as after a DMA sweep
    creep = {"kind": "creep", "preload_uN": 0.3, "preload_s": 0.5, "hold_uN": 1.0, "ramp_s": 0.2, "hold_s": 0.5}
    run = _run(c, sid, creep)
    assert run["status"] == "completed" and run["outcome"] is None, (run["outcome"], run["failure_reason"])
    rows = read_rows(console.sessions, run["id"])
    f_cmd = rows[:, COL["f_cmd_n"]]
    rate = run["rig"]["approach"]["rate_n_per_s"]
    n_approach = run["results"]["ticks"]["approach"]
    assert n_approach == pytest.approx((2.4e-6 - 0.3e-6) / rate / run["period_s"], rel=0.1)
    # A ramp at the bounded rate from the force at the start down to the preload, not a step.
    assert f_cmd[0] == pytest.approx(f0 * 1e-6, abs=0.05e-6)
    assert np.max(np.abs(np.diff(f_cmd[: n_approach + 1]))) <= rate * run["period_s"] * 1.01
    assert f_cmd[n_approach] == pytest.approx(0.3e-6)
    assert np.all(rows[:n_approach, COL["t_s"]] < 0) and rows[n_approach, COL["t_s"]] == 0.0
    programme = protocol_adapter.validate_python(creep).program()
    assert run["stored_ticks"] == run["expected_ticks"] == n_approach + int(round(programme.duration_s / run["period_s"]))


def test_hold_stops_the_programme_clock_and_resume_restarts_it(realistic: TestClient) -> None:
    c = realistic
    console = c.app.state.console  # type: ignore[attr-defined]
    sid = _sample(c, "F-hold")
    step = {"kind": "step", "preload_uN": 0.0, "step_uN": 0.3, "step_at_s": 1.0, "duration_s": 1.5}
    run_id = c.post("/api/runs", json={"sample_id": sid, "protocol": step}).json()["id"]
    time.sleep(0.4)
    r = c.post(f"/api/runs/{run_id}/hold")
    assert r.status_code == 200, r.text
    time.sleep(0.3)
    prog = c.get("/api/rig").json()["run"]
    assert prog["held"] is True and prog["phase"] == "held"
    time.sleep(0.5)
    assert c.post(f"/api/runs/{run_id}/resume").status_code == 200
    run = _finished(c, run_id)
    assert run["status"] == "completed", run["failure_reason"]
    hold = next(e for e in run["events"] if e["kind"] == "hold")
    resume = next(e for e in run["events"] if e["kind"] == "resume")
    a, b = hold["seq"], resume["seq"]
    held = b - a
    assert held == resume["data"]["held_ticks"] and held > 600  # ≈ 0.8 s held
    rows = read_rows(console.sessions, run_id)
    t = rows[:, COL["t_s"]]
    period = run["period_s"]
    assert np.all(t[a:b] == t[a - 1])  # the programme's clock stood still
    assert np.all(rows[a:b, COL["f_cmd_n"]] == rows[a - 1, COL["f_cmd_n"]])
    assert t[b] == pytest.approx(t[a - 1] + period)  # and went on from there
    assert np.all(np.diff(t[:a]) > 0) and np.all(np.diff(t[b:]) > 0)
    approach = run["results"]["ticks"]["approach"]
    assert rows.shape[0] == run["stored_ticks"] == approach + int(round(1.5 / period)) + held
    assert run["results"]["ticks"]["held"] == held
    r = c.post(f"/api/runs/{run_id}/hold")
    assert r.status_code == 409 and "not running" in r.text


def test_the_python_client_drives_the_rig_operations_of_a_real_server(tmp_path: Path) -> None:
    """Over `fibril serve` (the loop in its own process) on the realistic twin, through `app.client`."""
    from app.client import ConflictError, Console
    from tests.conftest import start_server

    srv = start_server(tmp_path / "data", {"FIBRIL_TWIN_MODEL": "realistic"})
    try:
        with Console(srv.url) as con:
            x0 = con.rig()["rig"]["x_p_um"]
            op = con.jog(-2.0)  # the twin's fibril goes slack
            assert op["op"] == "jog" and op["status"] == "done"
            assert con.rig()["rig"]["x_p_um"] == pytest.approx(x0 - 2.0, abs=0.01)
            tare = con.tare(200)
            assert tare["status"] == "done" and tare["result"]["n_ticks"] == 200
            assert con.rig()["rig"]["tare"]["at"]
            sample = con.create_sample("client-F", length_um=50, diameter_nm=200)
            found = con.find_slack(sample["id"], backoff_um=2.0, speed_um_per_s=2.0)
            assert found["status"] == "done", found
            assert con.sample(sample["id"])["slack_x_p_um"] == pytest.approx(found["result"]["slack_x_p_um"])
            run = con.start_run(sample["id"], {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.5,
                                               "hold_uN": 0.2, "ramp_s": 0.2, "hold_s": 2.0})
            with pytest.raises(ConflictError, match=f"run {run['id']} holds the rig"):
                con.jog(1.0)
            con.hold_run(run["id"])
            time.sleep(0.3)
            assert con.rig()["run"]["held"] is True
            con.resume_run(run["id"])
            ended = con.wait_run(run["id"])
            assert ended["status"] == "completed" and [e["kind"] for e in ended["events"]].count("hold") == 1
            assert ended["rig"]["strain_reference"]["kind"] == "slack"
            op = con.unload()
            assert op["status"] == "done" and abs(op["result"]["force_uN"]) < 0.01
            op = con.return_to("slack")
            assert op["status"] == "done"
            assert con.rig()["rig"]["x_p_um"] == pytest.approx(found["result"]["slack_x_p_um"], abs=0.01)
    finally:
        srv.stop()


def test_an_estop_ends_a_rig_operation_where_it_is_and_nothing_moves_until_rearmed(realistic: TestClient) -> None:
    c = realistic
    console = c.app.state.console  # type: ignore[attr-defined]
    x0 = c.get("/api/rig").json()["rig"]["x_p_um"]
    r = c.post("/api/rig/jog", json={"dx_um": -20, "speed_um_per_s": 5})  # 4 s of travel
    assert r.status_code == 202 and r.json()["rig"]["state"] == "jogging"
    time.sleep(0.5)
    assert c.post("/api/rig/estop").status_code == 200
    op = _op_or_state(c, "estopped")
    assert op["op"] == "jog" and op["status"] == "estop", op
    held = console.rig.true_position_m * 1e6
    assert x0 - 20 < held < x0 - 0.5  # stopped on the way
    assert c.post("/api/rig/jog", json={"dx_um": 1}).status_code == 409
    time.sleep(0.3)
    assert console.rig.true_position_m * 1e6 == pytest.approx(held, abs=1e-3)
    assert c.post("/api/rig/rearm").status_code == 200
    time.sleep(0.3)
    rig = c.get("/api/rig").json()["rig"]
    assert rig["state"] == "idle" and rig["x_p_um"] == pytest.approx(held, abs=0.01)  # re-arming moved nothing


def _op_or_state(c: TestClient, state: str, timeout: float = 10.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rig = c.get("/api/rig").json()["rig"]
        if rig["state"] == state and rig["operation"] and rig["operation"]["status"] != "running":
            return rig["operation"]  # type: ignore[no-any-return]
        time.sleep(0.02)
    raise AssertionError(f"rig {rig['state']}, operation {rig['operation']}")
