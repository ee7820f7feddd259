"""Windowed and decimated run data (GET /api/runs/{id}/data?t0_s=&t1_s=&max_points=) on a long stored run.

The run is written straight into the database as the recorder writes it (chunks of uneven length),
so a run of minutes costs no minutes; every expectation is recomputed here from the same rows.
"""

from __future__ import annotations

import csv
import io
from typing import Any

import numpy as np
import pytest

import long_runs
from api_util import stored
from app.loop import COL, NCOL
from app.runs import data as run_data
from app.storage import chunks
from conftest import wait_status
from long_runs import PERIOD_S

N_TICKS = 240_000  # 4 minutes at 1 kHz
SPIKE_SEQ = long_runs.spike_seq(N_TICKS)
SPIKE_N = long_runs.SPIKE_N
DIP_SEQ = long_runs.dip_seq(N_TICKS)


@pytest.fixture()
def long_run(db_app_client: Any) -> tuple[Any, int, np.ndarray, list[int]]:
    run_id, rows, starts = long_runs.store(db_app_client.app.state.console.sessions, N_TICKS)
    return db_app_client, run_id, rows, starts


def _get(c: Any, run_id: int, **params: Any) -> dict[str, Any]:
    r = c.get(f"/api/runs/{run_id}/data", params={"format": "json", **params})
    assert r.status_code == 200, r.text
    doc: dict[str, Any] = r.json()
    return doc


def _display(rows: np.ndarray) -> dict[str, np.ndarray]:
    """The display columns of SI rows, computed here from the scale factors by hand."""
    return {"seq": rows[:, COL["seq"]], "t_s": rows[:, COL["t_s"]], "f_uN": rows[:, COL["f_n"]] * 1e6,
            "x_p_um": rows[:, COL["x_p_m"]] * 1e6, "strain": rows[:, COL["strain"]],
            "late_us": rows[:, COL["late_s"]] * 1e6, "stress_MPa": rows[:, COL["f_n"]] / (np.pi * (200e-9) ** 2 / 4) / 1e6}


def test_decimation_keeps_every_buckets_extremes(long_run: Any) -> None:
    c, run_id, rows, _ = long_run
    doc = _get(c, run_id, max_points=2000)
    win = doc["window"]
    assert win["decimated"] and win["ticks"] == N_TICKS and doc["n"] <= 2000
    m = win["bucket_ticks"]
    assert m == int(np.ceil(N_TICKS / 1000))
    d = doc["data"]
    assert all(len(d[k]) == doc["n"] for k in doc["columns"]), "one length for every column"
    # The single-tick spike and dip are in the decimated view, at their own values.
    assert max(d["f_uN"]) == pytest.approx(SPIKE_N * 1e6, rel=1e-12)
    assert min(d["strain"]) == -0.5
    # Every bucket gives two points holding exactly its minimum and maximum, for every column, in time order.
    full = _display(rows)
    n_buckets = -(-N_TICKS // m)
    assert doc["n"] == 2 * n_buckets
    for name, col in full.items():
        got = np.asarray(d[name], dtype=float).reshape(n_buckets, 2)
        pad = np.full(n_buckets * m, np.nan)
        pad[:N_TICKS] = col
        b = pad.reshape(n_buckets, m)
        lo, hi = np.nanmin(b, axis=1), np.nanmax(b, axis=1)
        assert np.allclose(got.min(axis=1), lo, rtol=1e-12, atol=0), name
        assert np.allclose(got.max(axis=1), hi, rtol=1e-12, atol=0), name
        first_is_min = np.nanargmin(b, axis=1) <= np.nanargmax(b, axis=1)
        assert np.allclose(np.where(first_is_min, got[:, 0], got[:, 1]), lo, rtol=1e-12, atol=0), f"{name}: in time order"
    # seq and t_s run from each bucket's first tick to its last.
    assert d["seq"][:4] == [0, m - 1, m, 2 * m - 1] and d["seq"][-1] == N_TICKS - 1


def test_decimated_csv_is_the_json_view(long_run: Any) -> None:
    c, run_id, _, _ = long_run
    doc = _get(c, run_id, max_points=600, t0_s=10, t1_s=70)
    r = c.get(f"/api/runs/{run_id}/data", params={"max_points": 600, "t0_s": 10, "t1_s": 70})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    body = [row for row in csv.reader(io.StringIO(r.text)) if row and not row[0].startswith("#")]
    assert body[0] == doc["columns"]
    table = np.array(body[1:], dtype=float)
    assert table.shape[0] == doc["n"] <= 600
    for i, name in enumerate(doc["columns"]):
        assert np.allclose(table[:, i], doc["data"][name], rtol=1e-8, atol=0), name


def test_small_window_is_every_tick(long_run: Any) -> None:
    c, run_id, rows, _ = long_run
    doc = _get(c, run_id, t0_s=123.45, t1_s=123.46, max_points=2000)  # 10 ms around the spike: every tick
    assert not doc["window"]["decimated"] and doc["window"]["bucket_ticks"] == 1
    assert doc["data"]["seq"] == list(range(123450, 123461))
    assert doc["data"]["f_uN"][7] == pytest.approx(SPIKE_N * 1e6, rel=1e-12)
    doc = _get(c, run_id, t0_s=1.0, t1_s=2.999, max_points=2000)  # 2000 ticks, exactly the limit: still every tick
    assert doc["n"] == 2000 and not doc["window"]["decimated"]


def test_windows_at_chunk_boundaries_are_exact(long_run: Any) -> None:
    c, run_id, rows, starts = long_run
    bounds = starts + [N_TICKS]
    for k in (0, 1, 57, len(starts) // 2, len(starts) - 2, len(starts) - 1):
        a, b = bounds[k], bounds[k + 1]
        # exactly one chunk
        doc = _get(c, run_id, t0_s=a * PERIOD_S, t1_s=(b - 1) * PERIOD_S)
        assert doc["data"]["seq"] == list(range(a, b)), f"chunk {k}"
        # one tick past its end: the next chunk's first tick, and no other
        if b < N_TICKS:
            doc = _get(c, run_id, t0_s=a * PERIOD_S, t1_s=b * PERIOD_S)
            assert doc["data"]["seq"] == list(range(a, b + 1))
        # starting on the chunk's last tick
        doc = _get(c, run_id, t0_s=(b - 1) * PERIOD_S, t1_s=(b + 2) * PERIOD_S)
        assert doc["data"]["seq"] == list(range(b - 1, min(b + 3, N_TICKS)))


def test_window_equals_the_slice_of_the_full_read(long_run: Any) -> None:
    c, run_id, rows, _ = long_run
    full = _get(c, run_id)
    assert full["n"] == N_TICKS and not full["window"]["decimated"]
    t = np.asarray(full["data"]["t_s"])
    rng = np.random.default_rng(3)
    for _ in range(5):
        t0, t1 = np.sort(rng.uniform(0, N_TICKS * PERIOD_S, 2))
        doc = _get(c, run_id, t0_s=float(t0), t1_s=float(t1))
        keep = (t >= t0) & (t <= t1)
        assert doc["n"] == int(keep.sum()) > 0
        for name in full["columns"]:
            assert doc["data"][name] == list(np.asarray(full["data"][name])[keep]), name
    # and the full read is the stored rows, computed by hand
    for name, col in _display(rows).items():
        assert np.allclose(full["data"][name], col, rtol=1e-15, atol=0), name


def test_a_window_reads_only_its_chunks(long_run: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    c, run_id, _, starts = long_run
    unpacked: list[int] = []
    real = chunks.unpack

    def counting(blob: bytes, n_columns: int) -> np.ndarray:
        unpacked.append(1)
        return real(blob, n_columns)

    monkeypatch.setattr(chunks, "unpack", counting)
    doc = _get(c, run_id, t0_s=200.0, t1_s=210.0)
    assert doc["n"] == 10_001
    inside = sum(1 for s in starts if 200_000 <= s <= 210_000)
    assert inside <= len(unpacked) <= inside + 1, f"{len(unpacked)} chunks unpacked for a window that spans {inside + 1}"


def test_stream_reader_joins_rows_as_stored(long_run: Any) -> None:
    c, run_id, rows, _ = long_run
    sessions = c.app.state.console.sessions
    for s0, s1 in ((0, 1), (99, 101), (5_000, 70_123), (N_TICKS - 3, N_TICKS + 50)):
        got = run_data.read_rows(sessions, run_id, s0, s1)
        assert np.array_equal(got, rows[s0:min(s1, N_TICKS)])


@pytest.mark.parametrize(("params", "loc", "words"), [
    ({"t0_s": 5, "t1_s": 4}, ["query", "t1_s"], "before it starts"),
    ({"max_points": 1}, ["query", "max_points"], "greater than or equal to 2"),
    ({"t0_s": "nan"}, ["query", "t0_s"], "finite number"),
    ({"t1_s": -1}, ["query", "t1_s"], "greater than or equal to 0"),
    ({"format": "xlsx"}, ["query", "format"], "'parquet'"),
])
def test_bad_windows_are_refused_naming_the_field(long_run: Any, params: dict[str, Any], loc: list[str], words: str) -> None:
    c, run_id, _, _ = long_run
    before = stored(c)
    r = c.get(f"/api/runs/{run_id}/data", params=params)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert [e["loc"] for e in detail] == [loc] and words in detail[0]["msg"], detail
    assert stored(c) == before


def _check_aligned_buckets(doc: dict[str, Any], rows: np.ndarray, s0: int, s1: int) -> None:
    """Every bucket (cut at multiples of its size from seq 0, within s0 … s1) gives its min and max of every column
    in time order: recomputed here from the stored rows, one bucket at a time."""
    m = doc["window"]["bucket_ticks"]
    edges = sorted({s0, s1, *range((s0 // m + 1) * m, s1, m)})
    full = _display(rows)
    got = {name: np.asarray(doc["data"][name], dtype=float) for name in full}
    i = 0
    for a, b in zip(edges[:-1], edges[1:]):
        k = 1 if b - a == 1 else 2
        for name, col in full.items():
            seg = col[a:b]
            want = [seg[0]] if k == 1 else (
                [seg.min(), seg.max()] if np.argmin(seg) <= np.argmax(seg) else [seg.max(), seg.min()])
            assert np.allclose(got[name][i:i + k], want, rtol=1e-12, atol=0), (name, a, b)
        i += k
    assert i == doc["n"], "no point but the buckets'"


def test_a_coarse_view_reads_the_summary_and_gives_the_ticks_decimation(long_run: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    c, run_id, rows, _ = long_run
    unpacked: list[int] = []
    real = chunks.unpack

    def counting(blob: bytes, n_columns: int) -> np.ndarray:
        unpacked.append(n_columns)
        return real(blob, n_columns)

    monkeypatch.setattr(chunks, "unpack", counting)
    doc = _get(c, run_id, max_points=200)
    w = doc["window"]
    assert w["source"] == "summary of 1024-tick blocks" and w["bucket_ticks"] % 1024 == 0 and doc["n"] <= 200
    tick_chunks = sum(1 for n in unpacked if n == NCOL)
    assert tick_chunks == 0, f"{tick_chunks} chunks of ticks read for a whole-run view from the summary"
    assert len(unpacked) <= 5, "235 blocks of one level, stored 64 a row (the last one read again for the tail)"
    assert max(doc["data"]["f_uN"]) == pytest.approx(SPIKE_N * 1e6, rel=1e-12) and min(doc["data"]["strain"]) == -0.5
    _check_aligned_buckets(doc, rows, 0, N_TICKS)
    # and it is what decimating the ticks into the same buckets gives
    dec = run_data.MinMax(0, N_TICKS, 200, unit=1024)
    assert dec.bucket == w["bucket_ticks"]
    ticks_view = np.concatenate(list(dec.blocks(iter([rows]))))
    assert np.array_equal(ticks_view[:, COL["f_n"]] * 1e6, np.asarray(doc["data"]["f_uN"]))
    assert np.array_equal(ticks_view[:, COL["seq"]], np.asarray(doc["data"]["seq"]))


@pytest.mark.parametrize(("t0", "t1", "points"), [(10.5, 200.3, 50), (0.0, 239.999, 60), (3.0, 9.0, 2), (100.0, 101.5, 2)])
def test_windows_from_the_summary_are_exact_at_their_edges(long_run: Any, t0: float, t1: float, points: int) -> None:
    c, run_id, rows, _ = long_run
    doc = _get(c, run_id, t0_s=t0, t1_s=t1, max_points=points)
    s0, s1 = round(t0 / PERIOD_S), round(t1 / PERIOD_S) + 1
    assert doc["window"]["ticks"] == s1 - s0 and doc["n"] <= points
    assert doc["data"]["seq"][0] == s0 and doc["data"]["seq"][-1] == s1 - 1
    _check_aligned_buckets(doc, rows, s0, s1)


def test_the_recorder_writes_the_summary_of_the_ticks_it_stores(db_app_client: Any) -> None:
    from app.runs import summary

    c = db_app_client
    s = c.post("/api/samples", json={"label": "summarised", "diameter_nm": 200.0, "length_um": 50.0}).json()
    r = c.post("/api/runs", json={"sample_id": s["id"], "protocol": {
        "kind": "step", "preload_uN": 0.1, "step_uN": 0.3, "step_at_s": 0.5, "duration_s": 2.5}})
    assert r.status_code == 201, r.text
    run = wait_status(c, r.json()["id"], {"completed", "aborted", "failed"})
    sessions = c.app.state.console.sessions
    rows = run_data.read_rows(sessions, run["id"])
    n = rows.shape[0]
    approach = (run["rig"].get("approach") or {}).get("ticks", 0)  # the gentle start's ramp comes first
    assert n == run["stored_ticks"] == 2500 + approach
    assert summary.complete_levels(sessions, run["id"], n) == set(summary.LEVELS)
    for block in (1024, 4096):
        got = summary.read_blocks(sessions, run["id"], block, 0, -(-n // block))
        for j in range(got.shape[0]):
            seg = rows[j * block:(j + 1) * block]
            np.testing.assert_array_equal(got[j, summary.MIN], seg.min(axis=0))
            np.testing.assert_array_equal(got[j, summary.MAX], seg.max(axis=0))
            np.testing.assert_allclose(got[j, summary.MEAN], seg.mean(axis=0), rtol=1e-12, atol=1e-300)
            np.testing.assert_array_equal(got[j, summary.SEQ_MIN], seg[np.argmin(seg, axis=0), 0])
            np.testing.assert_array_equal(got[j, summary.SEQ_MAX], seg[np.argmax(seg, axis=0), 0])


def test_the_client_reads_windows_decimated_views_and_parquet(long_run: Any, tmp_path: Any) -> None:
    import pyarrow.parquet as pq

    from app.client import Console

    c, run_id, rows, _ = long_run
    con = Console("http://testserver", transport=c._transport)
    win = con.data(run_id, t0_s=100.0, t1_s=100.5)
    np.testing.assert_array_equal(win.seq, np.arange(100_000, 100_501))
    np.testing.assert_allclose(win.f_uN, rows[100_000:100_501, COL["f_n"]] * 1e6, rtol=1e-15)
    view = con.data(run_id, max_points=500)
    assert len(view) <= 500 and view.f_uN.max() == pytest.approx(SPIKE_N * 1e6, rel=1e-12)
    assert con.data_csv(run_id, t0_s=1, t1_s=1.002).splitlines()[-1].startswith("1002,")
    path = con.data_parquet(run_id, tmp_path / "w.parquet", t0_s=200.0, t1_s=200.009)
    assert pq.read_table(path).column("seq").to_pylist() == list(range(200_000, 200_010))


def test_a_recording_runs_view_reads_its_summary_so_far_and_the_ticks_after(db_app_client: Any,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    c = db_app_client
    run_id, rows, _ = long_runs.store(c.app.state.console.sessions, N_TICKS, label="still recording", finished=False)
    unpacked: list[int] = []
    real = chunks.unpack

    def counting(blob: bytes, n_columns: int) -> np.ndarray:
        unpacked.append(n_columns)
        return real(blob, n_columns)

    monkeypatch.setattr(chunks, "unpack", counting)
    doc = _get(c, run_id, max_points=200)
    assert doc["window"]["source"] == "summary of 1024-tick blocks" and doc["n"] <= 200
    # 192 blocks of 1024 ticks stored so far (three rows of 64): the 43 392 ticks after them are read as they are
    tick_chunks = sum(1 for n in unpacked if n == NCOL)
    assert 0 < tick_chunks < 1000, tick_chunks
    _check_aligned_buckets(doc, rows, 0, N_TICKS)
    assert max(doc["data"]["f_uN"]) == pytest.approx(SPIKE_N * 1e6, rel=1e-12) and min(doc["data"]["strain"]) == -0.5
