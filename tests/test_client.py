"""The Python client against a real console: samples, runs, queues, data as arrays, live stream, errors, token."""

from __future__ import annotations

import csv
import io
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.client import (
    AuthError,
    ConflictError,
    Console,
    ConsoleError,
    InvalidRequest,
    NotFoundError,
    RunData,
    WaitTimeout,
)
from app.protocols import CreepProtocol, StepProtocol
from app.sequences import SequenceFile
from conftest import ROOT, ServerProcess, free_port, start_server
from controller import ControllerKind, ControllerSettings

# No 3D view; a loose watchdog so a busy test machine does not fault the rig (loop timing is tested elsewhere).
SERVER_ENV = {"FIBRIL_VISER_ENABLED": "false", "FIBRIL_WATCHDOG_S": "1.0"}
TOKEN = "s3cret-token-for-tests"
CREEP = CreepProtocol(preload_uN=0.1, preload_s=0.2, hold_uN=1.0, ramp_s=0.05, hold_s=0.75)
STEP = StepProtocol(preload_uN=0.1, step_uN=0.4, step_at_s=0.3, duration_s=1.0)


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = start_server(tmp_path_factory.mktemp("client") / "data", SERVER_ENV)
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture
def con(srv: ServerProcess) -> Iterator[Console]:
    with Console(srv.url) as c:
        yield c


def test_importing_the_client_starts_nothing_and_loads_no_server_code() -> None:
    code = ("import sys, threading; import app.client; "
            "bad = [m for m in ('fastapi', 'uvicorn', 'sqlalchemy', 'app.console', 'app.api', 'viser') if m in sys.modules]; "
            "print(bad, threading.active_count())")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["[]", "1"], out.stdout + out.stderr


def test_no_console_at_the_address_is_a_console_error() -> None:
    with Console(f"http://127.0.0.1:{free_port()}", timeout_s=2) as c, pytest.raises(ConsoleError, match="cannot reach"):
        c.health()


def test_samples_are_created_and_found_by_exact_label(con: Console) -> None:
    a = con.create_sample("fib-1", length_um=50, diameter_nm=180, species="mouse", tissue="tail tendon")
    b = con.get_or_create_sample("fib-10", length_um=40, diameter_nm=250, species="rat")
    assert con.get_or_create_sample("fib-1", length_um=999)["id"] == a["id"]  # found, not changed
    assert con.sample("fib-1")["length_um"] == 50
    assert con.find_sample("fib-1")["id"] == a["id"]  # type: ignore[index]  # "fib-1" is also part of "fib-10"
    assert con.find_sample("fib-10")["id"] == b["id"]  # type: ignore[index]
    assert con.find_sample("fib") is None
    assert {s["id"] for s in con.samples(species="rat")} == {b["id"]}
    assert {s["id"] for s in con.samples(diameter_min_nm=200)} == {b["id"]}
    with pytest.raises(ConflictError, match="a sample labelled 'fib-1' exists already") as exc:
        con.create_sample("fib-1", length_um=1)
    assert exc.value.status_code == 409
    with pytest.raises(NotFoundError, match="no sample is labelled 'nope'"):
        con.sample("nope")


def test_a_run_started_with_the_models_returns_its_data_as_arrays(con: Console, srv: ServerProcess) -> None:
    sample = con.get_or_create_sample("client-run", length_um=50, diameter_nm=180)
    ctrl = ControllerSettings(kind=ControllerKind.TWO_DOF)
    run = con.start_run(sample, CREEP, ctrl)
    assert run["status"] in ("pending", "running") and run["controller"]["kind"] == "2dof"
    run = con.wait_run(run["id"], timeout_s=30)
    assert run["status"] == "completed"
    data = con.data(run["id"])
    assert isinstance(data, RunData) and data.run_id == run["id"]
    assert len(data) == run["stored_ticks"] == run["expected_ticks"]
    assert np.array_equal(data.seq, np.arange(len(data)))
    assert np.allclose(np.diff(data.t_s), run["period_s"])
    # The arrays are the CSV export, column for column (parsed here independently of the client).
    rows = [r for r in csv.reader(io.StringIO(con.data_csv(run["id"]))) if not (r and r[0].startswith("#"))]
    assert tuple(rows[0][:11]) == RunData.columns()  # then the derived strain_pct, stress_MPa
    table = np.array(rows[1:], dtype=float)[:, :11]
    np.testing.assert_allclose(data.as_array(), table, rtol=1e-8, atol=1e-12)
    # Key results agree with figures computed here from the arrays.
    hold = (data.t_s >= CREEP.preload_s + CREEP.ramp_s) & (data.t_s < CREEP.preload_s + CREEP.ramp_s + CREEP.hold_s)
    res = con.results(run["id"])
    assert res == run["key_results"]
    assert res["hold_force_mean_uN"] == pytest.approx(float(np.mean(data.f_uN[hold])), rel=1e-6)
    assert res["max_force_uN"] == pytest.approx(float(np.max(data.f_uN)), rel=1e-6)
    assert [r["id"] for r in con.runs(sample="client-run")] == [run["id"]]


def test_server_refusals_become_exceptions_with_the_servers_message(con: Console) -> None:
    sample = con.get_or_create_sample("client-errors", length_um=50)
    with pytest.raises(NotFoundError, match="run 999999 does not exist"):
        con.run(999999)
    # 50 µN is inside the model's bounds but above the twin's 20 µN force limit: the server names the field.
    with pytest.raises(InvalidRequest) as exc:
        con.start_run(sample, CREEP.model_copy(update={"hold_uN": 50.0}))
    assert exc.value.status_code == 422
    assert exc.value.errors[0][0] == "protocol.hold_uN" and "above the force limit" in exc.value.errors[0][1]
    no_length = con.create_sample("client-no-length")
    with pytest.raises(InvalidRequest, match="has no measured length"):
        con.start_run(no_length, STEP)
    with pytest.raises(ConflictError, match="not running"):
        con.abort_run(con.wait_run(con.start_run(sample, STEP)["id"])["id"])


def test_wait_gives_up_after_its_timeout(con: Console) -> None:
    sample = con.get_or_create_sample("client-wait", length_um=50)
    run = con.start_run(sample, CREEP.model_copy(update={"hold_s": 3.0}))
    with pytest.raises(WaitTimeout, match=f"run {run['id']} is still"):
        con.wait_run(run["id"], timeout_s=0.3)
    assert con.abort_run(run["id"])["status"] == "aborted"


def test_a_sequence_runs_as_a_queue_in_order(con: Console) -> None:
    a = con.get_or_create_sample("queue-A", length_um=50)
    b = con.get_or_create_sample("queue-B", length_um=60)
    seq = SequenceFile.model_validate({"rest_s": 0.3, "runs": [
        {"protocol": STEP.model_dump()}, {"protocol": CREEP.model_dump(), "sample": "queue-B"}]})
    seen: list[list[str]] = []
    q = con.start_queue(seq, sample="queue-A", name="client test")
    assert q["name"] == "client test" and [i["sample_id"] for i in q["items"]] == [a["id"], b["id"]]
    q = con.wait_queue(q["id"], timeout_s=60, on_change=lambda x: seen.append([i["status"] for i in x["items"]]))
    assert q["status"] == "completed"
    assert seen[-1] == ["completed", "completed"] and ["running", "pending"] in seen
    runs = con.queue_runs(q)
    assert [(r["kind"], r["sample_id"]) for r in runs] == [("step", a["id"]), ("creep", b["id"])]
    assert runs[0]["id"] < runs[1]["id"]
    with pytest.raises(ConflictError, match="completed already"):
        con.cancel_queue(q["id"])


def test_a_running_queue_holds_the_rig_and_can_be_cancelled(con: Console) -> None:
    sample = con.get_or_create_sample("queue-hold", length_um=50)
    with con.live() as live:  # opened first, so the queue's first event cannot pass unseen
        q = con.start_queue([CREEP.model_copy(update={"hold_s": 5.0}), STEP], sample=sample, rest_s=0.2)
        while True:  # follow the live stream until the queue's first run has started
            msg = live.recv(10)
            assert msg is not None, "no live frame in 10 s"
            if msg.get("type") == "queue" and msg.get("queue_id") == q["id"] and msg["event"] == "item_started":
                break
    with pytest.raises(ConflictError) as exc:
        con.start_run(sample, STEP)
    assert exc.value.status_code == 409 and str(q["id"]) in exc.value.message, exc.value.message
    assert con.cancel_queue(q["id"])["status"] == "cancelled"
    q = con.wait_queue(q["id"], timeout_s=10)  # until the aborted run is recorded on its item
    assert [i["status"] for i in q["items"]] == ["aborted", "cancelled"]
    assert con.wait_run(con.start_run(sample, STEP)["id"])["status"] == "completed"  # the rig is free again


def _first_frame(c: Console) -> dict[str, Any] | None:
    with c.live() as live:
        return live.recv(5)


def test_with_an_api_token_the_client_sends_it(tmp_path: Path) -> None:
    srv = start_server(tmp_path / "data", {**SERVER_ENV, "FIBRIL_API_TOKEN": TOKEN})
    try:
        with Console(srv.url) as anon:
            with pytest.raises(AuthError, match="Authorization: Bearer") as exc:
                anon.create_sample("t-1", length_um=10)
            assert exc.value.status_code == 401
            with pytest.raises(ConsoleError, match="API token missing or wrong"):
                _first_frame(anon)
        with Console(srv.url, token="wrong-token-123") as wrong, pytest.raises(AuthError, match="token is wrong"):
            wrong.create_sample("t-1", length_um=10)
        with Console(srv.url, token=TOKEN) as c:
            assert c.create_sample("t-1", length_um=10)["label"] == "t-1"
            frame = _first_frame(c)
            assert frame is not None and frame["type"] == "state"
    finally:
        srv.stop()


def test_run_data_is_a_dataframe_with_the_runs_metadata_in_attrs(con: Console) -> None:
    pd = pytest.importorskip("pandas")
    sample = con.get_or_create_sample("client-frame", length_um=50, diameter_nm=180)
    run = con.wait_run(con.start_run(sample, STEP)["id"], timeout_s=30)
    rd = con.run_data(run["id"])
    df = rd.to_pandas()
    assert isinstance(df, pd.DataFrame) and tuple(df.columns) == RunData.columns() and len(df) == run["stored_ticks"]
    # The same numbers as the arrays (and so the export), column for column.
    np.testing.assert_array_equal(df.to_numpy(dtype=float), con.data(run["id"]).as_array())
    attrs = df.attrs
    assert attrs["run_id"] == run["id"] and attrs["status"] == "completed" and attrs["kind"] == "step"
    assert attrs["sample"]["label"] == "client-frame" and attrs["sample"]["diameter_m"] == pytest.approx(180e-9)
    assert attrs["calibration"]["kc_n_per_m"] == run["rig"]["calibration_in_use"]["kc_n_per_m"]
    assert attrs["protocol"] == run["protocol"] and attrs["analysis_version"] == run["results"]["analysis"]["version"]
    assert attrs["units"]["f_uN"] == "µN" and attrs["units"]["strain"].startswith("1")
    # The plain arrays carry no metadata; `run_data` does.
    assert con.data(run["id"]).metadata == {} and rd.metadata["stored_ticks"] == run["stored_ticks"]


def test_result_rows_are_the_results_api_with_its_filters(con: Console, srv: ServerProcess) -> None:
    sample = con.get_or_create_sample("client-results", length_um=50, diameter_nm=200)
    run = con.wait_run(con.start_run(sample, STEP)["id"], timeout_s=30)
    rows = con.result_rows("step", label="client-results")
    assert [r["run_id"] for r in rows] == [run["id"]]
    assert rows == httpx_get(srv, "/api/results", kind="step", label="client-results")["rows"]
    assert con.result_rows("step", sample="client-results", status="aborted") == []
    text = con.results_csv("step", label="client-results")
    parsed = list(csv.DictReader(io.StringIO(text)))
    assert [int(r["run_id"]) for r in parsed] == [run["id"]]
    with pytest.raises(InvalidRequest):
        con.result_rows("tensile")


def test_estop_holds_the_rig_until_rearmed(con: Console) -> None:
    sample = con.get_or_create_sample("client-estop", length_um=50, diameter_nm=180)
    answer = con.estop()
    assert answer["accepted"] is True
    with pytest.raises(ConflictError):
        con.start_run(sample, STEP)
    assert con.rearm()["accepted"] is True
    run = con.wait_run(con.start_run(sample, STEP)["id"], timeout_s=30)
    assert run["status"] == "completed"


def test_calibrations_are_added_listed_read_and_selected(con: Console) -> None:
    rig_name = "twin"  # the test server's rig (FIBRIL_RIG_NAME default)
    record = {"rig_name": rig_name, "calibrated_on": "2026-12-01", "kc_n_per_m": 5.0, "kc_uncertainty_n_per_m": 0.25,
              "kc_method": "thermal tune", "force_sensitivity_n_per_v": 1e-6}
    first = con.add_calibration(record)
    second = con.add_calibration({**record, "calibrated_on": "2026-12-02"}, select=True)
    assert not first["selected"] and second["selected"]
    assert [c["id"] for c in con.calibrations(rig_name)][:2] == [second["id"], first["id"]]
    assert con.select_calibration(first["id"])["selected"]
    assert con.calibration(second["id"])["selected"] is False
    with pytest.raises(NotFoundError):
        con.calibration(999_999)
    with pytest.raises(InvalidRequest):
        con.add_calibration({**record, "kc_n_per_m": -1})


def httpx_get(srv: ServerProcess, path: str, **params: Any) -> Any:
    import httpx

    return httpx.get(srv.url + path, params=params, timeout=10).json()
