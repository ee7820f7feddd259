"""GET /api/samples/{id}/nominal: the controller's nominal fibril model from a sample's geometry, over a real server."""

from __future__ import annotations

import math
from collections.abc import Iterator

import httpx
import pytest

from tests.conftest import ServerProcess, start_server, wait_status

# Paper, Table 1: K_f 0.33 N/m, D_f 0.05 N·s/m, M_f 0.01 g; the sample's model keeps D_f/K_f and M_f/K_f.
PAPER_KF, PAPER_DF, PAPER_MF = 0.33, 0.05, 1e-5


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """One console for the module: each test registers its own samples."""
    srv = start_server(tmp_path_factory.mktemp("nominal") / "data")
    try:
        yield srv
    finally:
        srv.stop()


def _sample(c: httpx.Client, label: str, **fields: float) -> int:
    r = c.post("/api/samples", json={"label": label, **fields})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_nominal_model_from_diameter_length_and_modulus(console: ServerProcess) -> None:
    with console.client() as c:
        sid = _sample(c, "N-1", diameter_nm=200, length_um=50)
        r = c.get(f"/api/samples/{sid}/nominal")
        assert r.status_code == 200, r.text
        n = r.json()
        # K_f = E·A/L0 with A = πd²/4 at the default E = 300 MPa: 0.1885 N/m (the realistic twin's default fibril: 0.19 N/m linear).
        kf = 300e6 * math.pi * (200e-9) ** 2 / 4 / 50e-6
        assert n["kf_n_per_m"] == pytest.approx(kf, rel=1e-12)
        assert n["kf_n_per_m"] == pytest.approx(0.19, abs=0.005)
        assert n["df_ns_per_m"] == pytest.approx(kf * PAPER_DF / PAPER_KF, rel=1e-12)
        assert n["mf_kg"] == pytest.approx(kf * PAPER_MF / PAPER_KF, rel=1e-12)
        assert n["kc_n_per_m"] == 5.0 and n["modulus_MPa"] == 300
        assert "model" in n["kc_source"]  # the twin's own K_c, no calibration record

        # The modulus scales K_f linearly; a fibril twice as thick is four times as stiff.
        soft = c.get(f"/api/samples/{sid}/nominal", params={"modulus_MPa": 30}).json()
        assert soft["kf_n_per_m"] == pytest.approx(kf / 10, rel=1e-12)
        thick = _sample(c, "N-2", diameter_nm=400, length_um=50)
        assert c.get(f"/api/samples/{thick}/nominal").json()["kf_n_per_m"] == pytest.approx(4 * kf, rel=1e-12)

        # The result is a nominal model the controller accepts: a 2-DOF + MEC run with it starts and completes.
        model = {k: n[k] for k in ("kc_n_per_m", "kf_n_per_m", "df_ns_per_m", "mf_kg")}
        run = c.post("/api/runs", json={"sample_id": sid, "protocol": {"kind": "step", "step_at_s": 0.2, "duration_s": 0.5},
                                        "controller": {"kind": "2dof-mec", "nominal": model}})
        assert run.status_code == 201, run.text
        done = wait_status(c, run.json()["id"], {"completed", "aborted", "failed"})
        assert done["status"] == "completed"
        assert done["controller"]["kind"] == "2dof-mec" and done["controller"]["nominal"] == model

        # With a calibration record selected for the rig, K_c is the record's.
        record = {"rig_name": "twin", "calibrated_on": "2026-11-02", "kc_n_per_m": 4.2, "kc_uncertainty_n_per_m": 0.2,
                  "kc_method": "thermal tune", "force_sensitivity_n_per_v": 1e-6}
        cal = c.post("/api/calibrations", json=record, params={"select": True})
        assert cal.status_code == 201, cal.text
        n = c.get(f"/api/samples/{sid}/nominal").json()
        assert n["kf_n_per_m"] == pytest.approx(kf, rel=1e-12)
        assert n["kc_n_per_m"] == 4.2 and n["kc_source"] == f"calibration record {cal.json()['id']}"


def test_nominal_refuses_unknown_samples_missing_geometry_and_bad_moduli(console: ServerProcess) -> None:
    with console.client() as c:
        assert c.get("/api/samples/4242/nominal").status_code == 404
        no_d = _sample(c, "N-4", length_um=50)
        r = c.get(f"/api/samples/{no_d}/nominal")
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"] == ["path", "sample_id"] and "diameter_nm" in r.json()["detail"][0]["msg"]
        no_l = _sample(c, "N-5", diameter_nm=200)
        r = c.get(f"/api/samples/{no_l}/nominal")
        assert r.status_code == 422 and "length_um" in r.json()["detail"][0]["msg"]
        ok = _sample(c, "N-6", diameter_nm=200, length_um=50)
        for bad in ("0", "-5", "nan", "1e9"):
            r = c.get(f"/api/samples/{ok}/nominal", params={"modulus_MPa": bad})
            assert r.status_code == 422, bad
            assert r.json()["detail"][0]["loc"] == ["query", "modulus_MPa"]
        # A thick, short fibril at a high modulus is stiffer than any nominal the controller takes (K_f ≤ 1000 N/m).
        stiff = _sample(c, "N-7", diameter_nm=100_000, length_um=1)
        r = c.get(f"/api/samples/{stiff}/nominal", params={"modulus_MPa": 100_000})
        assert r.status_code == 422
        assert r.json()["detail"][0]["loc"] == ["query", "modulus_MPa"] and "kf_n_per_m" in r.json()["detail"][0]["msg"]
