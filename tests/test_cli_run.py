"""`fibril run` against a real console: exit codes, order and rests, live progress on a terminal, Ctrl-C, bad files."""

from __future__ import annotations

import json
import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import pytest

from conftest import ROOT, ServerProcess, start_server

REST_S = 0.5
STEP: dict[str, Any] = {"kind": "step", "preload_uN": 0.1, "step_uN": 0.4, "step_at_s": 0.3, "duration_s": 1.0}
CREEP: dict[str, Any] = {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.2, "hold_uN": 1.0, "ramp_s": 0.05, "hold_s": 0.75}
# On the twin a 0.5 µN step strains a 50 µm fibril by about 3 %: a 1 % strain limit is hit during the run.
STRAIN_LIMITED: dict[str, Any] = {**STEP, "strain_limit_pct": 1.0}
LONG_CREEP: dict[str, Any] = {**CREEP, "preload_s": 0.5, "hold_s": 20.0}
# No 3D view; a loose watchdog so a busy test machine does not fault the rig (loop timing is tested elsewhere).
SERVER_ENV = {"FIBRIL_VISER_ENABLED": "false", "FIBRIL_WATCHDOG_S": "1.0"}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    s = start_server(tmp_path_factory.mktemp("cli-run") / "data", SERVER_ENV)
    try:
        with s.client() as c:
            for label in ("fibril-A", "fibril-B"):
                r = c.post("/api/samples", json={"label": label, "length_um": 50.0, "diameter_nm": 180.0})
                assert r.status_code == 201, r.text
        yield s
    finally:
        s.stop()


def _env(srv: ServerProcess) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("FIBRIL_API_TOKEN", "FIBRIL_URL")}
    return {**env, "FIBRIL_URL": srv.url, "PYTHONUNBUFFERED": "1"}


def fibril(srv: ServerProcess, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=ROOT, env=_env(srv), capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def fibril_here(srv: ServerProcess, capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """`fibril run ...` in this process (for the cases refused before anything starts): exit code, stdout, stderr."""
    from app.cli import main

    code = main([args[0], "--server", srv.url, *args[1:]])
    out, err = capsys.readouterr()
    return code, out, err


def write(tmp_path: Path, doc: Any, name: str = "seq.json") -> Path:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc, indent=2), encoding="utf-8")
    return p


def counts(srv: ServerProcess) -> tuple[int, int]:
    """(runs, queues) stored on the console."""
    with srv.client() as c:
        return len(c.get("/api/runs", params={"limit": 1000}).json()), len(c.get("/api/queue").json())


def latest_queue(srv: ServerProcess) -> dict[str, Any]:
    with srv.client() as c:
        return c.get("/api/queue").json()[0]


def wait_queue_over(srv: ServerProcess, qid: int, timeout: float = 60) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    with srv.client() as c:
        while time.monotonic() < deadline:
            q = c.get(f"/api/queue/{qid}").json()
            if q["status"] in ("completed", "cancelled", "failed"):
                return q
            time.sleep(0.1)
    raise AssertionError(f"queue {qid} still {q['status']}")


def wait_running_run(srv: ServerProcess, timeout: float = 60) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    with srv.client() as c:
        while time.monotonic() < deadline:
            runs = c.get("/api/runs", params={"status": "running"}).json()
            if runs:
                return runs[0]
            time.sleep(0.05)
    raise AssertionError("no run started")


def _t(s: str) -> datetime:
    return datetime.fromisoformat(s.replace("Z", "+00:00"))


def test_sequence_runs_in_order_with_rests_and_exits_0(srv: ServerProcess, tmp_path: Path) -> None:
    seq = {"rest_s": REST_S, "runs": [{"protocol": STEP}, {"protocol": CREEP, "sample": "fibril-B"}, {"protocol": STEP}]}
    r = fibril(srv, "run", "--sample", "fibril-A", str(write(tmp_path, seq)))
    assert r.returncode == 0, r.stdout + r.stderr
    q = latest_queue(srv)
    assert q["status"] == "completed" and [i["status"] for i in q["items"]] == ["completed"] * 3
    with srv.client() as c:
        runs = [c.get(f"/api/runs/{i['run_id']}").json() for i in sorted(q["items"], key=lambda i: i["position"])]
        ids = {s["label"]: s["id"] for s in c.get("/api/samples").json()}
    assert [run["sample_id"] for run in runs] == [ids["fibril-A"], ids["fibril-B"], ids["fibril-A"]]
    assert [run["kind"] for run in runs] == ["step", "creep", "step"]
    assert runs[1]["protocol"]["hold_uN"] == CREEP["hold_uN"]
    # 1 s of programme after the gentle start's approach from rest to the preload
    assert all(run["stored_ticks"] == run["expected_ticks"] == 1000 + run["rig"]["approach"]["ticks"]
               for run in (runs[0], runs[2]))
    for a, b in zip(runs, runs[1:]):
        assert (_t(b["started_at"]) - _t(a["ended_at"])).total_seconds() >= REST_S  # the rest was kept
    # Each run's key results are printed as it ends, in order, with the figures the API stored.
    out = r.stdout
    heads = [m.start() for m in (re.search(rf"run {run['id']} \w+ completed", out) for run in runs) if m]
    assert len(heads) == 3 and heads == sorted(heads), out
    for run in runs:
        assert f"max force {run['key_results']['max_force_uN']:.4g} µN" in out
    assert f"creep strain at hold end (above the preload) {runs[1]['key_results']['creep_strain_end_pct']:.3g} %" in out
    assert "3 completed" in out


def test_a_run_hitting_its_strain_limit_aborts_and_exits_nonzero(srv: ServerProcess, tmp_path: Path) -> None:
    seq = {"rest_s": REST_S, "runs": [{"protocol": STEP}, {"protocol": STRAIN_LIMITED}, {"protocol": STEP}]}
    r = fibril(srv, "run", "--sample", "fibril-A", str(write(tmp_path, seq)))
    assert r.returncode == 1, r.stdout + r.stderr
    q = latest_queue(srv)
    assert q["status"] == "failed"
    assert [i["status"] for i in q["items"]] == ["completed", "aborted", "cancelled"], (q, r.stdout)
    assert re.search(r"\[2/3\] run \d+ step aborted after [\d.]+ s: strain limit exceeded", r.stdout), r.stdout
    assert "1 cancelled" in r.stdout


BAD_SYNTAX = '{"runs": [\n  {"protocol": {"kind": "step"}},\n  {"protocol": {"kind": "creep" "hold_uN": 1}}\n]}'
BAD_VALUE = json.dumps({"runs": [{"protocol": STEP}, {"protocol": {**CREEP, "hold_uN": -1}}]}, indent=2)


def _where(text: str, needle: str) -> tuple[int, int]:
    """1-based (line, column) of `needle` in `text`, counted independently of any parser."""
    for n, line in enumerate(text.splitlines(), start=1):
        if needle in line:
            return n, line.index(needle) + 1
    raise AssertionError(needle)


@pytest.mark.parametrize(("text", "expect"), [
    (BAD_SYNTAX, "line {0[0]}, column {0[1]}: Expecting ',' delimiter".format(_where(BAD_SYNTAX, '"hold_uN"'))),
    (BAD_VALUE, "runs[1].protocol.hold_uN (line {0[0]}): Input should be greater than 0 (got -1)".format(
        _where(BAD_VALUE, '"hold_uN": -1'))),
    (json.dumps({"runs": [{"protocol": STEP}], "rest": 3}), "rest (line 1): Extra inputs are not permitted (got 3)"),
    (json.dumps({"runs": [{"protocol": {**STEP, "kind": "stretch"}}]}), "runs[0].protocol (line 1): Input tag 'stretch'"),
    ("", "line 1, column 1: Expecting value"),
    ('{"runs": ' + "[" * 5000 + "]" * 5000 + "}", "nested too deeply"),
    ('{"runs": [], "rest_s": ' + "9" * 5000 + "}", "a number of more than 4300 digits"),
])
def test_a_malformed_file_is_rejected_before_anything_starts(srv: ServerProcess, tmp_path: Path, text: str,
                                                              expect: str, capsys: pytest.CaptureFixture[str]) -> None:
    before = counts(srv)
    code, _, err = fibril_here(srv, capsys, "run", "--sample", "fibril-A", str(write(tmp_path, text)))
    assert code == 2
    assert expect in err, err
    assert "nothing was started" in err
    assert counts(srv) == before


def test_unknown_sample_labels_and_rig_limits_are_refused_before_anything_starts(
        srv: ServerProcess, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = counts(srv)
    seq = write(tmp_path, {"runs": [{"protocol": STEP}, {"protocol": STEP, "sample": "no-such-fibril"}]})
    code, _, err = fibril_here(srv, capsys, "run", "--sample", "fibril-A", str(seq))
    assert code == 2 and "runs[1].sample: no sample is labelled 'no-such-fibril'" in err, err
    code, _, err = fibril_here(srv, capsys, "run", str(write(tmp_path, {"runs": [{"protocol": STEP}]})))
    assert code == 2 and "runs[0] name no sample; give --sample LABEL" in err, err
    # Within the model's bounds but above the rig's 20 µN force limit: the console names the run and field.
    too_strong = write(tmp_path, {"runs": [{"protocol": STEP}, {"protocol": {**CREEP, "hold_uN": 50}}]})
    code, _, err = fibril_here(srv, capsys, "run", "--sample", "fibril-A", str(too_strong))
    assert code == 2 and "runs[1].protocol.hold_uN: the protocol reaches 50 µN" in err, err
    assert counts(srv) == before


def test_check_validates_without_starting(srv: ServerProcess, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = counts(srv)
    yaml_text = "rest_s: 0.5\nruns:\n  - protocol: {kind: step, step_at_s: 0.3, duration_s: 1.0}\n"
    code, out, err = fibril_here(srv, capsys, "run", "--check", "--sample", "fibril-A",
                                 str(write(tmp_path, yaml_text, "seq.yaml")))
    assert code == 0 and "1 run, valid; samples found" in out, out + err
    one_protocol = write(tmp_path, {"kind": "creep", "hold_uN": 2.0, "hold_s": 5}, "creep.json")
    code, out, err = fibril_here(srv, capsys, "run", "--check", "--sample", "fibril-A", str(one_protocol))
    assert code == 0 and "1 run, valid" in out, out + err
    bad_creep = write(tmp_path, {"kind": "creep", "hold_s": -5}, "bad-creep.json")
    code, _, err = fibril_here(srv, capsys, "run", "--check", "--sample", "fibril-A", str(bad_creep))
    line = _where(bad_creep.read_text(), '"hold_s"')[0]
    assert code == 2 and f"hold_s (line {line}): Input should be greater than 0 (got -5)" in err, err
    bad = "runs:\n  - protocol:\n      kind: step\n      duration_s: 0\n"
    code, _, err = fibril_here(srv, capsys, "run", "--check", "--sample", "fibril-A", str(write(tmp_path, bad, "bad.yaml")))
    assert code == 2 and "runs[0].protocol.duration_s (line 4)" in err, err
    assert counts(srv) == before


def _read_until(fd: int, pattern: str, timeout: float, buf: list[str]) -> re.Match[str]:
    """Read a pty until `pattern` appears in all output so far."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                chunk = b""
            buf.append(chunk.decode(errors="replace"))
        m = re.search(pattern, "".join(buf))
        if m:
            return m
    raise AssertionError(f"{pattern!r} not seen in:\n{''.join(buf)[-3000:]}")


def test_on_a_terminal_progress_is_drawn_and_ctrl_c_can_abort(srv: ServerProcess, tmp_path: Path) -> None:
    seq = write(tmp_path, {"rest_s": REST_S, "runs": [{"protocol": LONG_CREEP}, {"protocol": STEP}]})
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "run", "--sample", "fibril-A", str(seq)], cwd=ROOT,
                            env={**_env(srv), "TERM": "xterm", "COLUMNS": "150"},
                            stdin=slave, stdout=slave, stderr=slave)
    os.close(slave)
    buf: list[str] = []
    try:
        # A redrawn progress line: bar, elapsed/total, phase, force in µN and strain in %, during the hold.
        total = LONG_CREEP['preload_s'] + LONG_CREEP['ramp_s'] + LONG_CREEP['hold_s']
        m = _read_until(master, r"\r\[1/2\] run (\d+) creep [█▌·]{24}\s+([\d.]+)/([\d.]+) s  creep hold\s+"
                                r"(-?[\d.]+) µN  strain\s+(-?[\d.]+) %", 60, buf)
        run_id = int(m.group(1))
        # The total: the protocol's, and the gentle start's approach from rest to the preload (≤ 0.5 s here).
        assert total - 0.05 <= float(m.group(3)) <= total + 0.55
        assert abs(float(m.group(4)) - LONG_CREEP["hold_uN"]) < 0.2  # holding about 1 µN
        assert float(m.group(5)) > 0.5  # the fibril is stretched by the hold (a few %)
        proc.send_signal(signal.SIGINT)
        _read_until(master, rf"\[a\] abort run {run_id} and cancel the rest of queue \d+", 10, buf)
        os.write(master, b"a\n")
        assert proc.wait(60) == 1, "".join(buf)
        _read_until(master, r"queue \d+ cancelled", 5, buf)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    with srv.client() as c:
        run = c.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "aborted" and run["stored_ticks"] < run["expected_ticks"] / 2
    q = latest_queue(srv)
    assert q["status"] == "cancelled" and [i["status"] for i in q["items"]] == ["aborted", "cancelled"]


def test_ctrl_c_without_a_terminal_detaches_and_the_queue_goes_on(srv: ServerProcess, tmp_path: Path) -> None:
    seq = write(tmp_path, {"rest_s": REST_S, "runs": [{"protocol": {**CREEP, "hold_s": 2.0}}, {"protocol": STEP}]})
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "run", "--sample", "fibril-A", str(seq)], cwd=ROOT,
                            env=_env(srv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_running_run(srv)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, out + err
    assert "stdin is not a terminal to ask on: detaching" in out
    q = wait_queue_over(srv, latest_queue(srv)["id"])
    assert q["status"] == "completed" and [i["status"] for i in q["items"]] == ["completed", "completed"]


def test_a_run_aborted_through_the_api_makes_fibril_run_exit_nonzero(srv: ServerProcess, tmp_path: Path) -> None:
    seq = write(tmp_path, {"rest_s": REST_S, "stop_on_failure": False,
                           "runs": [{"protocol": {**CREEP, "hold_s": 5.0}}, {"protocol": STEP}]})
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "run", "--sample", "fibril-A", str(seq)], cwd=ROOT,
                            env=_env(srv), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        run = wait_running_run(srv)
        assert httpx.post(f"{srv.url}/api/runs/{run['id']}/abort", timeout=10).status_code == 200
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out + err
    q = latest_queue(srv)
    # Without stop_on_failure the queue goes on after the abort; the exit code still reports it.
    assert q["status"] == "completed" and [i["status"] for i in q["items"]] == ["aborted", "completed"]
    assert f"run {run['id']} creep aborted" in out and "aborted by the operator" in out


def test_fibril_run_rides_out_a_console_restart(tmp_path: Path) -> None:
    """The console dies mid-run and comes back: fibril run says so, follows the resumed queue, reports the interruption."""
    data = tmp_path / "data"
    first = start_server(data, SERVER_ENV)
    second: ServerProcess | None = None
    with first.client() as c:
        assert c.post("/api/samples", json={"label": "fibril-R", "length_um": 50.0}).status_code == 201
    seq = write(tmp_path, {"rest_s": REST_S, "stop_on_failure": False,
                           "runs": [{"protocol": {**CREEP, "hold_s": 10.0}}, {"protocol": STEP}]})
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "run", "--sample", "fibril-R", str(seq)], cwd=ROOT,
                            env=_env(first), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        wait_running_run(first)
        first.stop(signal.SIGKILL)
        second = start_server(data, SERVER_ENV, port=first.port)
        with second.client() as c:
            q = c.get("/api/queue").json()[0]
            assert q["status"] == "paused" and [i["status"] for i in q["items"]] == ["interrupted", "pending"]
            assert c.post(f"/api/queue/{q['id']}/resume").status_code == 200
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
        first.stop()
        if second is not None:
            second.stop()
    assert proc.returncode == 1, out + err  # one run was interrupted
    assert "still trying" in out and "the console answers again" in out
    assert re.search(r"\[1/2\] run \d+ creep interrupted", out) and re.search(r"\[2/2\] run \d+ step completed", out), out
    assert "1 interrupted, 1 completed" in out


def test_the_result_line_names_a_ramps_tensile_figures() -> None:
    from app.cli._progress import results_line

    line = results_line({"max_force_uN": 3.14, "modulus_MPa": 300.07, "modulus_r2": 0.99977, "yield_stress_MPa": None,
                         "ultimate_stress_MPa": 99.93, "toughness_MJ_per_m3": 18.77})
    assert line == "max force 3.14 µN, modulus E 300.1 MPa, R² of E 0.99977, ultimate strength 99.93 MPa, toughness 18.8 MJ/m³"


def test_the_result_line_gives_each_figure_once_with_its_uncertainty() -> None:
    from app.cli._progress import results_line

    line = results_line({"modulus_MPa": 300.07, "modulus_u_MPa": 31.4, "strain_at_break_pct": 35.0,
                         "strain_at_break_u_pct": 0.0, "rupture_force_uN": 4.2, "rupture_strain_pct": 35.0})
    # The ramp's strain at break is its rupture point's strain: once; a zero uncertainty is no "± 0".
    assert line == "modulus E 300.1 ± 31 MPa, strain at break 35 %, rupture force 4.2 µN"
    # A run that broke outside a ramp (no strain at break) keeps its rupture strain.
    assert results_line({"rupture_strain_pct": 12.5}) == "rupture strain 12.5 %"
