"""`fibril samples` and `fibril runs`: --json is the API's answer, --csv parses to the same values, filters pass through."""

from __future__ import annotations

import csv
import io
import json
import os
import shlex
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from app.cli import main
from conftest import ROOT, ServerProcess, start_server, wait_status

SERVER_ENV = {"FIBRIL_VISER_ENABLED": "false", "FIBRIL_WATCHDOG_S": "1.0"}
SAMPLES = [
    {"label": "mouse-1", "species": "mouse", "tissue": "tail tendon", "diameter_nm": 180.0, "length_um": 50.0,
     "donor_age": "14 months", "notes": "first, with a comma, and \"quotes\""},
    {"label": "mouse-2", "species": "mouse", "tissue": "tail tendon", "diameter_nm": 410.0, "length_um": 45.5},
    {"label": "rat-1", "species": "rat", "tissue": "tail tendon", "diameter_nm": 325.0, "length_um": 60.0},
]
STEP = {"kind": "step", "preload_uN": 0.1, "step_uN": 0.4, "step_at_s": 0.2, "duration_s": 0.6}
CREEP = {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.1, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 0.4}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A console with three samples and three finished runs (an aborted step, a step, a creep)."""
    s = start_server(tmp_path_factory.mktemp("cli-lists") / "data", SERVER_ENV)
    try:
        with s.client() as c:
            ids = [c.post("/api/samples", json=body).json()["id"] for body in SAMPLES]
            # The strain-limited step comes first, from the unloaded rig (a run ends holding its last force).
            for sample_id, proto in ((ids[2], {**STEP, "strain_limit_pct": 1.0}), (ids[0], STEP), (ids[0], CREEP)):
                r = c.post("/api/runs", json={"sample_id": sample_id, "protocol": proto})
                assert r.status_code == 201, r.text
                wait_status(c, r.json()["id"], {"completed", "aborted", "failed"})
        yield s
    finally:
        s.stop()


def fibril(srv: ServerProcess, capsys: pytest.CaptureFixture[str], *args: str) -> str:
    code = main([*args, "--server", srv.url])
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


def api(srv: ServerProcess, path: str, **params: Any) -> Any:
    return httpx.get(srv.url + path, params=params, timeout=10).json()


def test_samples_json_is_the_api_answer_with_the_same_filters(srv: ServerProcess, capsys: pytest.CaptureFixture[str]) -> None:
    assert json.loads(fibril(srv, capsys, "samples", "--json")) == api(srv, "/api/samples")
    got = json.loads(fibril(srv, capsys, "samples", "--json", "--species", "mouse", "--diameter-min-nm", "200"))
    assert got == api(srv, "/api/samples", species="mouse", diameter_min_nm=200)
    assert [s["label"] for s in got] == ["mouse-2"]
    got = json.loads(fibril(srv, capsys, "samples", "--json", "--has-run-kind", "creep"))
    assert [s["label"] for s in got] == ["mouse-1"]
    assert [s["label"] for s in json.loads(fibril(srv, capsys, "samples", "--json", "--label", "RAT"))] == ["rat-1"]


def test_samples_csv_has_display_units_and_the_api_values(srv: ServerProcess, capsys: pytest.CaptureFixture[str]) -> None:
    rows = list(csv.DictReader(io.StringIO(fibril(srv, capsys, "samples", "--csv"))))
    expected = api(srv, "/api/samples")
    assert {"diameter_nm", "length_um", "run_count"} <= set(rows[0])
    assert len(rows) == len(expected) == 3
    for row, s in zip(rows, expected):
        assert int(row["id"]) == s["id"] and row["label"] == s["label"]
        assert float(row["diameter_nm"]) == s["diameter_nm"] and float(row["length_um"]) == s["length_um"]
        assert int(row["run_count"]) == s["run_count"]
        assert row["notes"] == (s["notes"] or "")
    assert rows[0]["notes"] == SAMPLES[0]["notes"]  # commas and quotes survive CSV quoting


def test_samples_table_lists_every_sample(srv: ServerProcess, capsys: pytest.CaptureFixture[str]) -> None:
    lines = fibril(srv, capsys, "samples").splitlines()
    assert lines[0].split()[:3] == ["id", "label", "species"]
    assert [line.split()[1] for line in lines[1:]] == ["mouse-1", "mouse-2", "rat-1"]


def test_runs_json_is_the_api_answer_with_the_same_filters(srv: ServerProcess, capsys: pytest.CaptureFixture[str]) -> None:
    assert json.loads(fibril(srv, capsys, "runs", "--json")) == api(srv, "/api/runs")
    sid = api(srv, "/api/samples", label="mouse-1")[0]["id"]
    got = json.loads(fibril(srv, capsys, "runs", "--json", "--sample", "mouse-1", "--kind", "step"))
    assert got == api(srv, "/api/runs", sample_id=sid, kind="step") and len(got) == 1
    assert json.loads(fibril(srv, capsys, "runs", "--json", "--sample", str(sid))) == api(srv, "/api/runs", sample_id=sid)
    aborted = json.loads(fibril(srv, capsys, "runs", "--json", "--status", "aborted"))
    assert [r["sample"]["label"] for r in aborted] == ["rat-1"]


def test_runs_csv_flattens_results_and_protocol_with_units_in_names(srv: ServerProcess,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    rows = list(csv.DictReader(io.StringIO(fibril(srv, capsys, "runs", "--csv"))))
    expected = api(srv, "/api/runs")
    assert len(rows) == len(expected) == 3
    for row, run in zip(rows, expected):
        assert int(row["id"]) == run["id"] and row["status"] == run["status"] and row["kind"] == run["kind"]
        assert row["sample_label"] == run["sample"]["label"]
        # The duration actually run (its stored ticks), and apart from it the one planned.
        assert float(row["duration_s"]) == pytest.approx(run["stored_ticks"] * run["period_s"])
        assert float(row["planned_s"]) == pytest.approx(run["expected_ticks"] * run["period_s"])
        for key, value in run["key_results"].items():
            assert float(row[key]) == value, key  # every digit kept
        for key, value in run["protocol"].items():
            if key != "kind":
                assert row[f"protocol.{key}"] == ("" if value is None else str(value)), key
        assert row["failure_reason"] == (run["failure_reason"] or "")
    creep = next(r for r in rows if r["kind"] == "creep")
    assert float(creep["protocol.hold_uN"]) == CREEP["hold_uN"] and float(creep["hold_force_mean_uN"]) > 0


def test_an_aborted_run_shows_the_time_it_ran_not_the_time_planned(srv: ServerProcess,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    rows = list(csv.DictReader(io.StringIO(fibril(srv, capsys, "runs", "--csv", "--status", "aborted"))))
    (row,) = rows
    with srv.client() as c:
        run = c.get(f"/api/runs/{row['id']}").json()
    approach_s = run["rig"]["approach"]["ticks"] * run["period_s"]  # the gentle start's ramp, planned with the run
    assert 0 < float(row["duration_s"]) < float(row["planned_s"]) == pytest.approx(STEP["duration_s"] + approach_s, abs=2e-3)
    table = fibril(srv, capsys, "runs", "--status", "aborted").splitlines()
    col = table[0].split().index("duration_s")
    assert float(table[1].split()[col]) == pytest.approx(float(row["duration_s"]), rel=1e-3)


def test_output_to_a_closed_pipe_ends_quietly(srv: ServerProcess) -> None:
    """`fibril runs --csv | head -1`: the reader goes away; no traceback, the shell's broken-pipe status."""
    env = {k: v for k, v in os.environ.items() if k not in ("FIBRIL_API_TOKEN", "FIBRIL_URL")}
    for args in (["runs", "--csv"], ["runs", "--json"], ["samples"]):
        p = subprocess.run(f"{shlex.quote(sys.executable)} -m app.cli {' '.join(args)} --server {srv.url} | head -c 1",
                           shell=True, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60,
                           executable="/bin/bash")
        assert len(p.stdout) == 1 and p.stderr == "", (args, p.stderr)
    # The same through the entry point directly, its stdout a pipe closed before it writes.
    r, w = os.pipe()
    os.close(r)
    proc = subprocess.run([sys.executable, "-m", "app.cli", "runs", "--csv", "--server", srv.url], cwd=ROOT, env=env,
                          stdout=w, stderr=subprocess.PIPE, text=True, timeout=60)
    os.close(w)
    assert proc.returncode == 141 and "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr


def test_runs_table_shows_status_and_reason(srv: ServerProcess, capsys: pytest.CaptureFixture[str]) -> None:
    out = fibril(srv, capsys, "runs")
    lines = out.splitlines()
    assert "max_force_uN" in lines[0] and len(lines) == 4
    assert [line.split()[2] for line in lines[1:]] == ["creep", "step", "step"]  # newest first
    assert "aborted" in lines[3] and "strain limit exceeded" in lines[3] and "rat-1" in lines[3]


def test_an_unknown_sample_label_is_an_error(srv: ServerProcess, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["runs", "--sample", "nobody", "--server", srv.url]) == 2
    assert "no sample is labelled 'nobody'" in capsys.readouterr().err
