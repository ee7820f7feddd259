"""Calibration records over the API: stored with dates, selected per rig, snapshotted into runs, used for strain."""

from __future__ import annotations

import numpy as np

from tests.conftest import ServerProcess, wait_status

RECORD = {
    "rig_name": "twin", "calibrated_on": "2026-11-02", "kc_n_per_m": 4.0, "kc_uncertainty_n_per_m": 0.2,
    "kc_method": "thermal tune", "force_sensitivity_n_per_v": 1e-6, "notes": "cantilever C7",
}


def test_a_selected_record_is_snapshotted_and_sets_the_strain(server: ServerProcess) -> None:
    with server.client() as c:
        first = c.post("/api/calibrations", json={**RECORD, "calibrated_on": "2026-10-01", "kc_n_per_m": 5.0},
                       params={"select": True}).json()
        second = c.post("/api/calibrations", json=RECORD).json()
        assert first["selected"] and not second["selected"]
        assert c.post(f"/api/calibrations/{second['id']}/select").json()["selected"]
        listed = c.get("/api/calibrations", params={"rig_name": "twin"}).json()
        assert [r["id"] for r in listed] == [second["id"], first["id"]]  # newest calibration first
        assert [r["selected"] for r in listed] == [True, False]

        sid = c.post("/api/samples", json={"label": "cal", "length_um": 40}).json()["id"]
        run = c.post("/api/runs", json={"sample_id": sid, "protocol": {"kind": "step", "duration_s": 1.0, "step_at_s": 0.3}}).json()
        run = wait_status(c, run["id"], {"completed"})
        used = run["rig"]["calibration_in_use"]
        assert used["source"] == "record" and used["id"] == second["id"]
        assert used["kc_n_per_m"] == 4.0 and used["kc_method"] == "thermal tune"
        data = c.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()["data"]
        x, f, eps = (np.asarray(data[k]) for k in ("x_p_um", "f_uN", "strain"))
        # strain = (x_p − f/Kc − (x_p0 − f0/Kc)) / L0 with the record's Kc (4 N/m), not the twin's 5 N/m.
        elong_um = x - f / 4.0
        expected = (elong_um - elong_um[0]) / 40.0
        assert np.allclose(eps - eps[0], expected, atol=1e-9)
        assert not np.allclose(eps - eps[0], (x - f / 5.0 - (x[0] - f[0] / 5.0)) / 40.0, atol=1e-6)


def test_calibration_input_is_checked(server: ServerProcess) -> None:
    with server.client() as c:
        bad = c.post("/api/calibrations", json={**RECORD, "kc_n_per_m": -1})
        assert bad.status_code == 422 and "kc_n_per_m" in str(bad.json()["detail"])
        bad = c.post("/api/calibrations", json={**RECORD, "kc_uncertainty_n_per_m": 9})
        assert bad.status_code == 422
        assert c.post("/api/calibrations/999/select").status_code == 404
        assert c.get("/api/calibrations").json() == []
