"""Runs end to end over a real `fibril serve` on the twin: live websocket stream, stored ticks, exports, SQLite chunks."""

from __future__ import annotations

import asyncio
import csv
import io
import math
import sqlite3
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import orjson
import pytest
from websockets.asyncio.client import connect

from app.analysis import RESULTS_VERSION
from conftest import ServerProcess, start_server

EXPORT_HEADER = ["seq", "t_s", "f_cmd_uN", "f_uN", "x_p_cmd_um", "x_p_um", "strain", "x_ff_um", "x_fb_um",
                 "f_cmp_uN", "late_us", "strain_pct", "stress_MPa"]
STORED_COLUMNS = 11  # seq, t_s, f_cmd, f, x_p_cmd, x_p, strain, x_ff, x_fb, f_cmp, late (SI)
FINISHED = {"completed", "aborted", "failed", "interrupted"}


@pytest.fixture(scope="module")
def srv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """One console for the runs of this module (they run one after another)."""
    s = start_server(tmp_path_factory.mktemp("runs") / "data")
    try:
        yield s
    finally:
        s.stop()


@dataclass
class Live:
    """What a websocket client saw of one run."""

    first: dict[str, Any]
    run: dict[str, Any]
    ticks: list[tuple[float, dict[str, Any]]] = field(default_factory=list)  # (receive time [s], frame)
    gaps: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)


async def _run_live(srv: ServerProcess, body: dict[str, Any], timeout_s: float) -> Live:
    async with connect(srv.ws_url, max_size=None, open_timeout=10) as ws:
        first = orjson.loads(await asyncio.wait_for(ws.recv(), 5))
        async with httpx.AsyncClient(base_url=srv.url, timeout=10) as c:
            r = await c.post("/api/runs", json=body)
        assert r.status_code == 201, r.text
        live = Live(first, r.json())
        run_id = live.run["id"]
        deadline = time.monotonic() + timeout_s
        while True:
            msg = orjson.loads(await asyncio.wait_for(ws.recv(), max(0.1, deadline - time.monotonic())))
            if msg["type"] == "ticks" and msg["run_id"] == run_id:
                live.ticks.append((time.monotonic(), msg))
            elif msg["type"] == "gap":
                live.gaps.append(msg)
            elif msg["type"] == "run" and msg.get("run_id") == run_id:
                live.events.append(msg)
                if msg["event"] in FINISHED:
                    return live


def run_live(srv: ServerProcess, body: dict[str, Any], timeout_s: float = 30) -> Live:
    """Start a run while a websocket client reads the stream; return once the client sees the run end."""
    return asyncio.run(_run_live(srv, body, timeout_s))


def new_sample(c: httpx.Client, label: str, length_um: float = 50.0) -> dict[str, Any]:
    r = c.post("/api/samples", json={"label": label, "length_um": length_um, "diameter_nm": 180.0,
                                     "species": "mouse", "tissue": "tail tendon"})
    assert r.status_code == 201, r.text
    return r.json()  # type: ignore[no-any-return]


def get_data(c: httpx.Client, run_id: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The run's ticks from the JSON and the CSV export, column by column."""
    j = c.get(f"/api/runs/{run_id}/data", params={"format": "json"})
    assert j.status_code == 200
    doc = j.json()
    assert doc["columns"] == EXPORT_HEADER
    js = {k: np.asarray(doc["data"][k], dtype=float) for k in EXPORT_HEADER}
    assert doc["n"] == js["seq"].size
    r = c.get(f"/api/runs/{run_id}/data", params={"format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = [x for x in csv.reader(io.StringIO(r.text)) if not (x and x[0].startswith("#"))]  # past the metadata
    assert rows[0] == EXPORT_HEADER
    table = np.array(rows[1:], dtype=float)
    cs = {k: table[:, i] for i, k in enumerate(EXPORT_HEADER)}
    return js, cs


def stored_chunks(db: Path, run_id: int) -> list[tuple[int, int, bytes]]:
    """(seq0, n, blob) of a run's chunks, read straight from the SQLite file."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return con.execute("SELECT seq0, n, data FROM run_chunks WHERE run_id = ? ORDER BY seq0", (run_id,)).fetchall()
    finally:
        con.close()


def check_run(srv: ServerProcess, c: httpx.Client, sample: dict[str, Any], live: Live, duration_s: float) -> dict[str, Any]:
    """Every check common to all kinds; returns the finished run."""
    run_id = live.run["id"]
    assert live.first["type"] == "state" and "rig" in live.first and "run" in live.first
    assert live.first["rig"]["state"] == "idle"

    run = c.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "completed", run
    assert [e["event"] for e in live.events] == ["started", "completed"]
    period = run["period_s"]
    approach = run["rig"]["approach"]["ticks"]  # the gentle start: a ramp from rest to the first setpoint
    n = approach + round(duration_s / period)
    assert run["expected_ticks"] == n and run["stored_ticks"] == n

    # Live: every tick 0..n−1 exactly once, in order, no gap markers, streamed while the run runs (frames
    # from its start to its end, each second of run time in several frames). The frame rate itself
    # (25/s by default) is a machine figure: benchmarks/console_load.py measures it under load.
    assert not live.gaps
    seq_live = np.concatenate([np.asarray([f["seq0"] + i for i in range(f["n"])]) for _, f in live.ticks])
    for _, f in live.ticks:
        assert len(f["f_uN"]) == f["n"] == len(f["t_s"])
    np.testing.assert_array_equal(seq_live, np.arange(n))
    t_recv = np.array([t for t, _ in live.ticks])
    span = t_recv[-1] - t_recv[0]
    assert span > 0.8 * duration_s and len(live.ticks) >= 2 * duration_s

    js, cs = get_data(c, run_id)
    np.testing.assert_array_equal(js["seq"], np.arange(n))
    np.testing.assert_array_equal(cs["seq"], np.arange(n))
    np.testing.assert_allclose(js["t_s"], (np.arange(n) - approach) * period, rtol=0, atol=1e-12)
    for k in EXPORT_HEADER:
        np.testing.assert_allclose(cs[k], js[k], rtol=1e-8, atol=1e-9, err_msg=k)
    # The live frames carry the same numbers as the store.
    f_live = np.concatenate([np.asarray(f["f_uN"], dtype=float) for _, f in live.ticks])
    np.testing.assert_allclose(f_live, js["f_uN"], rtol=1e-12, atol=0)

    # Strain from the exported columns, the rig's Kc and the sample's L0, with the reference the loop took
    # from one read of the rig just before tick 0 (stored with the "started" event).
    kc = run["rig"]["kc_n_per_m"]
    l0_m = sample["length_um"] * 1e-6
    assert run["sample"]["length_m"] == pytest.approx(l0_m, rel=1e-12)
    started = [e for e in run["events"] if e["kind"] == "started"]
    assert len(started) == 1
    x_p0, f0 = started[0]["data"]["x_p0_m"], started[0]["data"]["f0_n"]
    assert abs(x_p0 - cs["x_p_um"][0] * 1e-6) < 50e-9 and abs(f0 - cs["f_uN"][0] * 1e-6) < 50e-9
    strain = (cs["x_p_um"] * 1e-6 - cs["f_uN"] * 1e-6 / kc - x_p0 + f0 / kc) / l0_m
    np.testing.assert_allclose(cs["strain"], strain, rtol=0, atol=2e-9)
    assert float(np.ptp(cs["strain"])) > 1e-3  # the fibril did stretch: the check above compares non-trivial values
    # The command is x_p0 + x_ff + x_fb (eq. 4) wherever it is inside the travel.
    np.testing.assert_allclose(cs["x_p_cmd_um"], x_p0 * 1e6 + cs["x_ff_um"] + cs["x_fb_um"], rtol=0, atol=1e-6)

    # The chunks in the file: packed float64 blobs with continuous seq0, flushed at least every 200 ms.
    chunks = stored_chunks(srv.data_dir / "fibril.sqlite", run_id)
    seq0s = [s for s, _, _ in chunks]
    ns = [k for _, k, _ in chunks]
    assert seq0s == list(np.cumsum([0] + ns[:-1])) and sum(ns) == n
    assert len(chunks) >= duration_s / 0.2
    blob_rows = np.concatenate([np.frombuffer(zlib.decompress(b), dtype="<f8").reshape(-1, STORED_COLUMNS)
                                for _, _, b in chunks])
    np.testing.assert_array_equal(blob_rows[:, 0], np.arange(n))
    np.testing.assert_allclose(blob_rows[:, 3] * 1e6, js["f_uN"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(blob_rows[:, 6], js["strain"], rtol=1e-12, atol=0)

    t = run["timing"]
    assert t["ticks"] == n
    assert t["lateness_max_s"] == pytest.approx(float(np.max(js["late_us"])) * 1e-6, rel=1e-9)
    assert t["ticks_late_over_period"] == int(np.count_nonzero(js["late_us"] * 1e-6 > period))
    assert isinstance(t["priority"]["granted"], bool)
    run["_data"] = cs
    return run


def test_step_run_streams_and_stores_every_tick(srv: ServerProcess) -> None:
    with srv.client() as c:
        sample = new_sample(c, "step-1", length_um=40.0)
        proto = {"kind": "step", "preload_uN": 0.2, "step_uN": 0.5, "step_at_s": 1.0, "duration_s": 3.0}
        live = run_live(srv, {"sample_id": sample["id"], "protocol": proto, "controller": {"kind": "2dof-mec"}})
        run = check_run(srv, c, sample, live, 3.0)
        d = run["_data"]
        # The command: the gentle start's ramp from rest to the preload (t < 0), then the step itself.
        ramp = d["t_s"] < 0
        assert ramp.sum() == run["rig"]["approach"]["ticks"] > 0
        assert np.all(np.diff(d["f_cmd_uN"][ramp]) > 0) and d["f_cmd_uN"][ramp][-1] == pytest.approx(0.2, abs=1e-9)
        expect_cmd = np.where(d["t_s"] < 1.0 - 1e-9, 0.2, 0.7)
        np.testing.assert_allclose(d["f_cmd_uN"][~ramp], expect_cmd[~ramp], rtol=0, atol=1e-9)
        assert run["results"]["version"] == RESULTS_VERSION and "step" not in run["results"], "one copy of the step figures"
        step = run["results"]["analysis"]["metrics"]
        assert step["step_n"] == pytest.approx(0.5e-6, rel=1e-9)
        # The force settled on the command: final mean within 5 nN of 0.7 µN (sensor noise is a few nN).
        late = d["t_s"] > 2.5
        assert abs(float(np.mean(d["f_uN"][late])) - 0.7) < 5e-3
        assert run["key_results"]["overshoot_uN"] == pytest.approx(step["overshoot_n"] * 1e6)
        # Raw against the command: settled in ±5 % of the step (3 nN of noise is below that), the band reported.
        assert step["settling_band_n"] == pytest.approx(0.05 * 0.5e-6)
        assert step["settling_time_s"] is not None and run["key_results"]["settling_time_s"] == step["settling_time_s"]
        assert run["key_results"]["smoothed_overshoot_pct"] == step["smoothed"]["overshoot_pct"]
        listed = c.get("/api/samples/" + str(sample["id"])).json()["runs"]
        assert [r["id"] for r in listed] == [run["id"]] and listed[0]["key_results"]["rise_time_s"] == step["rise_time_s"]


def test_creep_run_streams_and_stores_every_tick(srv: ServerProcess) -> None:
    with srv.client() as c:
        sample = new_sample(c, "creep-1")
        proto = {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.3, "hold_uN": 1.0, "ramp_s": 0.05,
                 "hold_s": 1.0, "recovery_s": 0.3}
        duration = 0.3 + 0.05 + 1.0 + 0.05 + 0.3
        live = run_live(srv, {"sample_id": sample["id"], "protocol": proto})
        run = check_run(srv, c, sample, live, duration)
        d = run["_data"]
        hold = (d["t_s"] >= 0.35) & (d["t_s"] < 1.35)
        np.testing.assert_allclose(d["f_cmd_uN"][hold], 1.0, rtol=0, atol=1e-9)
        creep = run["results"]["analysis"]
        assert "creep" not in run["results"], "one copy of the creep figures: the analysis"
        assert creep["hold_force_mean_n"] == pytest.approx(float(np.mean(d["f_uN"][hold])) * 1e-6, rel=1e-6)
        # Strain from the preload's zero (the mean over its last half), from the exported strain column.
        zero = float(np.mean(d["strain"][(d["t_s"] >= 0.15) & (d["t_s"] < 0.3)]))
        assert creep["strain_at_hold_end"] == pytest.approx(float(d["strain"][hold][-1]) - zero, abs=3e-5)
        assert run["key_results"]["creep_strain_end_pct"] == pytest.approx(creep["strain_at_hold_end"] * 100)
        assert creep["creep_rate_per_s"] > 0  # the plastic extension (eq. 19) creeps


def test_dma_run_streams_and_stores_every_tick(srv: ServerProcess) -> None:
    with srv.client() as c:
        sample = new_sample(c, "dma-1")
        proto = {"kind": "dma", "mean_uN": 1.0, "amplitude_uN": 0.2, "frequencies_hz": [5.0, 10.0], "cycles": 4,
                 "preload_s": 0.2, "rest_s": 0.1}
        duration = 0.2 + 4 / 5.0 + 0.1 + 4 / 10.0
        live = run_live(srv, {"sample_id": sample["id"], "protocol": proto, "controller": {"kind": "2dof"}})
        run = check_run(srv, c, sample, live, duration)
        d = run["_data"]
        t = d["t_s"]
        first = (t >= 0.2) & (t < 1.0)
        np.testing.assert_allclose(d["f_cmd_uN"][first], 1.0 + 0.2 * np.sin(2 * math.pi * 5.0 * (t[first] - 0.2)),
                                   rtol=0, atol=1e-8)
        second = (t >= 1.1) & (t < 1.5 - 1e-9)
        np.testing.assert_allclose(d["f_cmd_uN"][second], 1.0 + 0.2 * np.sin(2 * math.pi * 10.0 * (t[second] - 1.1)),
                                   rtol=0, atol=1e-8)
        res = run["results"]
        prog = t >= 0  # the record's figures are of the programme's own ticks (the approach left out)
        assert res["max_force_n"] == pytest.approx(float(np.max(d["f_uN"][prog])) * 1e-6, rel=1e-6)
        assert 1.1e-6 < res["max_force_n"] < 1.4e-6
        assert res["force_error_rms_n"] == pytest.approx(
            float(np.sqrt(np.mean((d["f_cmd_uN"][prog] - d["f_uN"][prog]) ** 2))) * 1e-6, rel=1e-4)
        assert run["controller_kind"] == "2dof"
