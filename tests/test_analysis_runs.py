"""Analysis of runs on the realistic twin over a real server: stored with the run, redone on request, queried across samples.

The rules of POST /api/runs/{id}/analyze (409 while a run runs, 404) and admission on the realistic twin are
tested in process in tests/test_api_runs.py.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from pathlib import Path

import pytest

from hardware.sim.fibril_analytic import complex_modulus_pa
from hardware.sim.fibril_plant import RealisticFibrilParams
from tests.conftest import ServerProcess, start_server, wait_status


@pytest.fixture
def realistic(tmp_path: Path) -> Iterator[ServerProcess]:
    srv = start_server(tmp_path / "data", {"FIBRIL_TWIN_MODEL": "realistic"})
    try:
        yield srv
    finally:
        srv.stop()


def _sample(c, label: str, species: str, d_nm: float) -> int:  # type: ignore[no-untyped-def]
    r = c.post("/api/samples", json={"label": label, "species": species, "tissue": "tail tendon",
                                     "diameter_nm": d_nm, "length_um": 50})
    return int(r.json()["id"])


def test_dma_and_creep_results_are_stored_redone_and_queried(realistic: ServerProcess) -> None:
    with realistic.client() as c:
        mouse = _sample(c, "M-1", "mouse", 300)
        rat = _sample(c, "R-1", "rat", 150)
        dma = {"kind": "dma", "mean_uN": 2.5, "amplitude_uN": 0.4, "frequencies_hz": [2.0, 5.0], "cycles": 8, "preload_s": 1.0}
        run = c.post("/api/runs", json={"sample_id": mouse, "protocol": dma}).json()
        run = wait_status(c, run["id"], {"completed", "aborted", "failed"}, timeout=60)
        assert run["status"] == "completed", run["failure_reason"]
        a = run["results"]["analysis"]
        assert a["version"] and not a.get("error")
        assert [p["frequency_hz"] for p in a["points"]] == [2.0, 5.0]
        # At 2.5 µN on a 300 nm fibril (35 MPa) the twin is in its linear region: E′ near the model's.
        fib = RealisticFibrilParams()
        for p in a["points"]:
            e = complex_modulus_pa(fib, p["frequency_hz"])
            assert p["storage_modulus_pa"] == pytest.approx(e.real, rel=0.05)
            assert 0 < p["tan_delta"] < 0.2
            assert p["cycles_analysed"] >= 4

        creep = {"kind": "creep", "preload_uN": 0.2, "preload_s": 1.0, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 4.0}
        crun = c.post("/api/runs", json={"sample_id": rat, "protocol": creep}).json()
        crun = wait_status(c, crun["id"], {"completed", "aborted", "failed"}, timeout=60)
        ca = crun["results"]["analysis"]
        assert not ca.get("error"), ca
        assert ca["hold_force_mean_n"] == pytest.approx(0.8e-6, rel=0.02)
        js = list(ca["compliance_at"].values())
        assert js == sorted(js) and js[0] > 0  # creep: compliance grows with time

        # Redo on request: same version, same numbers.
        again = c.post(f"/api/runs/{run['id']}/analyze").json()["results"]["analysis"]
        assert again["points"][0]["storage_modulus_pa"] == pytest.approx(a["points"][0]["storage_modulus_pa"], rel=1e-12)

        res = c.get("/api/results", params={"kind": "dma", "species": "mouse"}).json()
        assert res["n"] == 2 and {r["frequency_hz"] for r in res["rows"]} == {2.0, 5.0}
        assert all(r["label"] == "M-1" and r["diameter_nm"] == 300 for r in res["rows"])
        assert res["rows"][0]["storage_modulus_MPa"] == pytest.approx(a["points"][0]["storage_modulus_pa"] / 1e6)
        assert c.get("/api/results", params={"kind": "dma", "diameter_max_nm": 200}).json()["n"] == 0
        creep_res = c.get("/api/results", params={"kind": "creep", "diameter_min_nm": 100, "diameter_max_nm": 200}).json()
        assert creep_res["n"] == 1 and creep_res["rows"][0]["label"] == "R-1"
        text = c.get("/api/results", params={"kind": "dma", "format": "csv"}).text
        rows = list(csv.DictReader(io.StringIO(text)))
        assert len(rows) == 2 and float(rows[1]["frequency_hz"]) == 5.0 and rows[1]["species"] == "mouse"
