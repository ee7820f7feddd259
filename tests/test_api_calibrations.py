"""/api/calibrations in process (`app_client`): records stored with dates, one selected per rig, snapshotted
into runs and used for their strain; bad records refused naming the field."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from api_util import locs, stored
from conftest import wait_status

RECORD = {
    "rig_name": "twin", "calibrated_on": "2026-11-02", "kc_n_per_m": 4.0, "kc_uncertainty_n_per_m": 0.2,
    "kc_method": "thermal tune", "force_sensitivity_n_per_v": 1e-6, "notes": "cantilever C7",
}


def _add(c: Any, select: bool = False, **fields: Any) -> dict[str, Any]:
    r = c.post("/api/calibrations", json={**RECORD, **fields}, params={"select": select} if select else None)
    assert r.status_code == 201, r.text
    return r.json()  # type: ignore[no-any-return]


def test_a_selected_record_is_snapshotted_and_sets_the_strain(app_client: Any) -> None:
    c = app_client
    first = _add(c, select=True, calibrated_on="2026-10-01", kc_n_per_m=5.0)
    second = _add(c)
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
    # Selecting another record later changes new runs only: this run keeps the record it started with.
    assert c.post(f"/api/calibrations/{first['id']}/select").status_code == 200
    assert c.get(f"/api/runs/{run['id']}").json()["rig"]["calibration_in_use"]["id"] == second["id"]


def test_a_record_reads_back_as_stored(app_client: Any) -> None:
    rec = _add(app_client, piezo_command_scale_m_per_v=10e-6)
    got = app_client.get(f"/api/calibrations/{rec['id']}").json()
    assert got == rec
    assert (got["rig_name"], got["calibrated_on"], got["kc_n_per_m"]) == ("twin", "2026-11-02", 4.0)
    assert got["record"]["notes"] == "cantilever C7" and got["record"]["piezo_command_scale_m_per_v"] == 10e-6


def test_each_rig_has_its_own_selected_record(app_client: Any) -> None:
    twin = _add(app_client, select=True)
    other = _add(app_client, select=True, rig_name="rig-2")
    assert app_client.get(f"/api/calibrations/{twin['id']}").json()["selected"], "selecting on rig-2 leaves the twin's"
    newer = _add(app_client, rig_name="rig-2", calibrated_on="2026-12-01")
    app_client.post(f"/api/calibrations/{newer['id']}/select")
    by_rig = {r["id"]: r["selected"] for r in app_client.get("/api/calibrations").json()}
    assert by_rig == {twin["id"]: True, other["id"]: False, newer["id"]: True}
    assert [r["id"] for r in app_client.get("/api/calibrations", params={"rig_name": "rig-2"}).json()] == [newer["id"],
                                                                                                      other["id"]]
    assert app_client.get("/api/calibrations", params={"rig_name": "rig-3"}).json() == []


def test_calibration_input_is_checked(app_client: Any) -> None:
    c = app_client
    bad = c.post("/api/calibrations", json={**RECORD, "kc_n_per_m": -1})
    assert bad.status_code == 422 and "kc_n_per_m" in str(bad.json()["detail"])
    bad = c.post("/api/calibrations", json={**RECORD, "kc_uncertainty_n_per_m": 9})
    assert bad.status_code == 422
    assert c.post("/api/calibrations/999/select").status_code == 404
    assert c.get("/api/calibrations").json() == []


@pytest.mark.parametrize("change, field", [
    ({"rig_name": None}, "rig_name"), ({"rig_name": ""}, "rig_name"), ({"rig_name": "twin\u0000"}, "rig_name"),
    ({"calibrated_on": "yesterday"}, "calibrated_on"), ({"calibrated_on": "2026-02-30"}, "calibrated_on"),
    ({"kc_n_per_m": 0}, "kc_n_per_m"), ({"kc_n_per_m": 1e5}, "kc_n_per_m"), ({"kc_method": None}, "kc_method"),
    ({"force_sensitivity_n_per_v": "one"}, "force_sensitivity_n_per_v"), ({"humidity_pct": 40}, "humidity_pct"),
])
def test_a_bad_record_is_422_naming_the_field_and_stores_nothing(app_client: Any, change: dict[str, Any], field: str) -> None:
    body = {k: v for k, v in {**RECORD, **change}.items() if v is not None}
    r = app_client.post("/api/calibrations", json=body, params={"select": True})
    assert r.status_code == 422 and any(loc[:2] == ["body", field] for loc in locs(r)), r.text
    assert stored(app_client)["calibrations"] == 0


def test_a_zero_force_sensitivity_is_refused(app_client: Any) -> None:
    r = app_client.post("/api/calibrations", json={**RECORD, "force_sensitivity_n_per_v": 0})
    assert r.status_code == 422 and "force_sensitivity_n_per_v" in r.text, r.text
    assert app_client.get("/api/calibrations").json() == []


@pytest.mark.parametrize("path, loc", [("/api/calibrations/0", ["path", "calibration_id"]),
                                       ("/api/calibrations?rig_name=" + "r" * 101, ["query", "rig_name"]),
                                       ("/api/calibrations?rig_name=%09", ["query", "rig_name"])])
def test_bad_ids_and_filters_are_422_naming_them(app_client: Any, path: str, loc: list[str]) -> None:
    r = app_client.get(path)
    assert r.status_code == 422 and locs(r) == [loc], r.text


def test_a_bad_select_flag_is_422_and_stores_nothing(app_client: Any) -> None:
    r = app_client.post("/api/calibrations", json=RECORD, params={"select": "perhaps"})
    assert r.status_code == 422 and locs(r) == [["query", "select"]], r.text
    assert stored(app_client)["calibrations"] == 0


def test_unknown_records_are_404(app_client: Any) -> None:
    _add(app_client, select=True)
    for method, path in (("GET", "/api/calibrations/4242"), ("POST", "/api/calibrations/4242/select")):
        r = app_client.request(method, path)
        assert r.status_code == 404 and "4242" in r.json()["detail"], (path, r.text)
    assert [r["selected"] for r in app_client.get("/api/calibrations").json()] == [True], "the selection stays"


# -- InvOLS, K_c inputs, derived force sensitivity ----------------------------------------------------------
def _ramp(invols: float = 4.2e-7, noise_v: float = 3e-3, seed: int = 1) -> dict[str, list[float]]:
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 3e-6, 400)
    v = 0.05 + np.clip(x - 1.1e-6, 0.0, None) / invols + rng.normal(0.0, noise_v, x.size)
    return {"x_p_m": x.tolist(), "volts": v.tolist()}


def test_a_fresh_invols_makes_a_new_selected_record_and_reports_the_change(app_client: Any) -> None:
    c = app_client
    old = _add(c, select=True, invols_m_per_v=2.5e-7, invols_uncertainty_m_per_v=5e-9, invols_measured_on="2026-11-02",
               invols_method="contact ramp", force_sensitivity_n_per_v=1e-6)  # 4 N/m × 250 nm/V
    assert old["invols_m_per_v"] == 2.5e-7 and old["force_relative_uncertainty"] == pytest.approx(np.hypot(0.05, 0.02))
    r = c.post(f"/api/calibrations/{old['id']}/invols", json={**_ramp(), "measured_on": "2026-12-01"})
    assert r.status_code == 201, r.text
    got = r.json()
    new = got["calibration"]
    assert got["invols_m_per_v"] == pytest.approx(4.2e-7, rel=0.005)
    assert got["invols_change_pct"] == pytest.approx(100 * (got["invols_m_per_v"] / 2.5e-7 - 1))
    assert got["previous_invols_source"] == "record" and got["derived_from"] == old["id"]
    assert new["id"] != old["id"] and new["selected"] and new["calibrated_on"] == "2026-12-01"
    assert new["force_sensitivity_n_per_v"] == pytest.approx(4.0 * got["invols_m_per_v"])
    rec = new["record"]
    assert rec["invols_measured_on"] == "2026-12-01" and rec["kc_measured_on"] == "2026-11-02"
    assert rec["derived_from_record"] == old["id"] and "contact ramp against a rigid stop" in rec["invols_method"]
    assert got["free_level_v"] == pytest.approx(0.05, abs=0.01)
    # The old record is unchanged and no longer selected; runs get the new one.
    again = c.get(f"/api/calibrations/{old['id']}").json()
    assert again["record"] == old["record"] and not again["selected"]


def test_a_fresh_invols_on_a_record_without_one_compares_with_the_implied_invols(app_client: Any) -> None:
    old = _add(app_client)  # 1 uN/V on 4 N/m: 250 nm/V implied
    got = app_client.post(f"/api/calibrations/{old['id']}/invols", json={**_ramp(), "select": False}).json()
    assert got["previous_invols_source"].startswith("implied")
    assert got["previous_invols_m_per_v"] == pytest.approx(2.5e-7)
    assert not got["calibration"]["selected"]


@pytest.mark.parametrize("body, message", [
    ({"x_p_m": [0.0, 1e-6], "volts": [0.0, 1.0]}, "too few points"),
    ({**_ramp(), "volts": _ramp()["volts"][:-1]}, "x_p_m has 400 samples and volts 399"),
    ({"x_p_m": _ramp()["x_p_m"], "volts": [0.1] * 400}, "no clear contact"),
])
def test_a_ramp_without_a_trustworthy_invols_is_422_and_stores_nothing(app_client: Any, body: dict[str, Any],
                                                                        message: str) -> None:
    old = _add(app_client, select=True)
    r = app_client.post(f"/api/calibrations/{old['id']}/invols", json=body)
    assert r.status_code == 422 and locs(r) == [["body", "volts"]] and message in r.text, r.text
    assert stored(app_client)["calibrations"] == 1


def test_invols_input_is_checked_at_the_edge(app_client: Any) -> None:
    old = _add(app_client)
    r = app_client.post(f"/api/calibrations/{old['id']}/invols", json={**_ramp(), "x_p_m": ["a"] * 400})
    assert r.status_code == 422 and locs(r)[0][:2] == ["body", "x_p_m"]
    r = app_client.post(f"/api/calibrations/{old['id']}/invols", json={**_ramp(), "select": "perhaps"})
    assert r.status_code == 422 and locs(r) == [["body", "select"]]
    r = app_client.post("/api/calibrations/4242/invols", json=_ramp())
    assert r.status_code == 404 and "4242" in r.text
    assert stored(app_client)["calibrations"] == 1


def test_kc_inputs_and_invols_through_the_api(app_client: Any) -> None:
    tune = {"method": "thermal_tune", "temperature_k": 296.0, "resonance_hz": 31e3, "quality_factor": 45.0,
            "medium": "air", "psd_fit_dc_m2_per_hz": 2.0e-27, "psd_fit_dc_uncertainty_m2_per_hz": 1e-28,
            "correction_factor": 0.8174}
    body = {"rig_name": "twin", "calibrated_on": "2026-11-02", "kc_inputs": tune, "invols_m_per_v": 4e-7,
            "invols_uncertainty_m_per_v": 4e-9, "invols_measured_on": "2026-11-02", "invols_method": "ramp"}
    r = app_client.post("/api/calibrations", json=body)
    assert r.status_code == 201, r.text
    got = r.json()
    kc = 0.8174 * 1.380649e-23 * 296.0 / (np.pi * 31e3 * 45.0 * 2.0e-27 / 2)
    assert got["kc_n_per_m"] == pytest.approx(kc) and got["record"]["kc_method"] == "thermal tune in air"
    assert got["force_sensitivity_n_per_v"] == pytest.approx(kc * 4e-7)
    assert got["force_relative_uncertainty"] == pytest.approx(np.hypot(0.05, 0.01))
    bad = app_client.post("/api/calibrations", json={**body, "force_sensitivity_n_per_v": 1e-6})
    assert bad.status_code == 422 and "disagrees with K_eff·InvOLS" in bad.text and "1e-06 N/V" in bad.text
    bad = app_client.post("/api/calibrations", json={**body, "kc_inputs": {**tune, "method": "guess"}})
    assert bad.status_code == 422 and any(loc[:2] == ["body", "kc_inputs"] for loc in locs(bad)), bad.text
    assert stored(app_client)["calibrations"] == 1


def test_a_load_position_correction_sets_the_stiffness_runs_use(app_client: Any) -> None:
    rec = _add(app_client, select=True, lever_length_m=200e-6, load_offset_m=20e-6)
    assert rec["kc_effective_n_per_m"] == pytest.approx(4.0 * (200 / 180) ** 3)
    sid = app_client.post("/api/samples", json={"label": "lp", "length_um": 40}).json()["id"]
    run = app_client.post("/api/runs", json={"sample_id": sid, "protocol": {"kind": "step", "duration_s": 0.5, "step_at_s": 0.2}}).json()
    run = wait_status(app_client, run["id"], {"completed"})
    used = run["rig"]["calibration_in_use"]
    assert used["kc_effective_n_per_m"] == pytest.approx(4.0 * (200 / 180) ** 3) and used["kc_n_per_m"] == 4.0
    data = app_client.get(f"/api/runs/{run['id']}/data", params={"format": "json"}).json()["data"]
    x, f, eps = (np.asarray(data[k]) for k in ("x_p_um", "f_uN", "strain"))
    k_eff = 4.0 * (200 / 180) ** 3
    assert np.allclose(eps - eps[0], (x - f / k_eff - (x[0] - f[0] / k_eff)) / 40.0, atol=1e-9)
