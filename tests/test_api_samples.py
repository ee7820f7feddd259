"""/api/samples in process (`app_client`): round trips, filters, and refusals that change nothing.

The nominal-model endpoint's tests are here too (they were a real server's; nothing in them needs one).
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from api_util import FINISHED, locs, sample, step, stored
from conftest import wait_status

FULL = {"label": "MTT-01", "species": "mouse", "tissue": "tail tendon", "donor_age": "14 months",
        "diameter_nm": 180.5, "length_um": 52.25, "notes": "first line\nsecond line"}


def _fields(s: dict[str, Any]) -> dict[str, Any]:
    return {k: s[k] for k in FULL}


def test_a_sample_round_trips_through_create_read_update_and_delete(app_client: Any) -> None:
    created = sample(app_client, **FULL)
    assert _fields(created) == FULL, "the answer is the sample as sent, in the units sent"
    assert created["run_count"] == 0 and created["id"] >= 1
    got = app_client.get(f"/api/samples/{created['id']}").json()
    assert _fields(got) == FULL and got["runs"] == []
    assert [s["id"] for s in app_client.get("/api/samples").json()] == [created["id"]]

    r = app_client.patch(f"/api/samples/{created['id']}", json={"length_um": 48.0, "notes": None, "label": "MTT-01b"})
    assert r.status_code == 200, r.text
    expected = {**FULL, "length_um": 48.0, "notes": None, "label": "MTT-01b"}
    assert _fields(r.json()) == expected, "the fields given change, the others stay"
    assert _fields(app_client.get(f"/api/samples/{created['id']}").json()) == expected
    # An empty patch changes nothing; the sample's own label is no conflict with itself.
    assert _fields(app_client.patch(f"/api/samples/{created['id']}", json={}).json()) == expected
    assert app_client.patch(f"/api/samples/{created['id']}", json={"label": "MTT-01b"}).status_code == 200

    assert app_client.delete(f"/api/samples/{created['id']}").status_code == 204
    assert app_client.get(f"/api/samples/{created['id']}").status_code == 404
    assert app_client.get("/api/samples").json() == []
    assert stored(app_client)["samples"] == 0


@pytest.mark.parametrize("method, suffix", [("GET", ""), ("PATCH", ""), ("DELETE", ""), ("GET", "/nominal"),
                                            ("GET", "/identified")])
def test_an_unknown_sample_is_404_naming_it(app_client: Any, method: str, suffix: str) -> None:
    sample(app_client, "the only one", length_um=50, diameter_nm=200)
    r = app_client.request(method, f"/api/samples/4242{suffix}", json={"notes": "x"} if method == "PATCH" else None)
    assert r.status_code == 404 and "4242" in r.json()["detail"], r.text
    assert [s["label"] for s in app_client.get("/api/samples").json()] == ["the only one"]


@pytest.mark.parametrize("sample_id", ["0", "-3", "2147483648", "one"])
def test_an_id_outside_1_to_2_31_is_422_naming_the_path(app_client: Any, sample_id: str) -> None:
    r = app_client.get(f"/api/samples/{sample_id}")
    assert r.status_code == 422 and locs(r) == [["path", "sample_id"]], r.text


def test_a_second_sample_with_a_label_is_409_and_changes_nothing(app_client: Any) -> None:
    a = sample(app_client, "A", length_um=40)
    b = sample(app_client, "B", length_um=60)
    r = app_client.post("/api/samples", json={"label": "A", "length_um": 99})
    assert r.status_code == 409 and "'A'" in r.json()["detail"], r.text
    r = app_client.patch(f"/api/samples/{b['id']}", json={"label": "A", "length_um": 99})
    assert r.status_code == 409 and "'A'" in r.json()["detail"], r.text
    # Neither the refused create nor the refused patch (not even its other field) was kept.
    assert [(s["label"], s["length_um"]) for s in app_client.get("/api/samples").json()] == [("A", 40), ("B", 60)]
    assert app_client.get(f"/api/samples/{a['id']}").json()["length_um"] == 40


# (body, the field the answer must name, a word of its message)
BAD_CREATES: list[tuple[dict[str, Any], str, str]] = [
    ({}, "label", "required"),
    ({"label": 12}, "label", "string"),
    ({"label": ""}, "label", "at least 1"),
    ({"label": "x", "length_um": "long"}, "length_um", "number"),
    ({"label": "x", "length_um": 0.5}, "length_um", "greater than or equal to 1"),
    ({"label": "x", "length_um": 100_001}, "length_um", "less than or equal to 100000"),
    ({"label": "x", "diameter_nm": -200}, "diameter_nm", "greater than or equal to 1"),
    ({"label": "x", "species": "mouse\nrat"}, "species", "control characters"),
    ({"label": "x", "donor_age": "y" * 101}, "donor_age", "at most 100"),
    ({"label": "x", "colour": "red"}, "colour", "Extra inputs"),
]


@pytest.mark.parametrize("body, field, word", BAD_CREATES, ids=[f"{f}-{w}" for _, f, w in BAD_CREATES])
def test_a_bad_sample_is_422_naming_the_field_and_stores_nothing(app_client: Any, body: dict[str, Any], field: str,
                                                                  word: str) -> None:
    r = app_client.post("/api/samples", json=body)
    assert r.status_code == 422, r.text
    errors = r.json()["detail"]
    assert any(e["loc"] == ["body", field] and word in e["msg"] for e in errors), errors
    assert app_client.get("/api/samples").json() == []


@pytest.mark.parametrize("body, field", [({"label": None}, "label"), ({"label": "  "}, "label"),
                                         ({"length_um": 0}, "length_um"), ({"diameter_nm": "thin"}, "diameter_nm"),
                                         ({"runs": []}, "runs"), ({"id": 7}, "id")])
def test_a_bad_patch_is_422_naming_the_field_and_changes_nothing(app_client: Any, body: dict[str, Any], field: str) -> None:
    s = sample(app_client, **FULL)
    r = app_client.patch(f"/api/samples/{s['id']}", json=body)
    assert r.status_code == 422 and ["body", field] in locs(r), r.text
    assert _fields(app_client.get(f"/api/samples/{s['id']}").json()) == FULL


@pytest.mark.parametrize("params, name", [
    ({"has_run_kind": "bend"}, "has_run_kind"), ({"diameter_min_nm": -1}, "diameter_min_nm"),
    ({"diameter_max_nm": "wide"}, "diameter_max_nm"), ({"diameter_min_nm": "inf"}, "diameter_min_nm"),
    ({"limit": 0}, "limit"), ({"limit": 1001}, "limit"), ({"offset": -1}, "offset"),
    ({"label": "x" * 201}, "label"), ({"species": "a\tb"}, "species"),
])
def test_a_bad_filter_is_422_naming_the_query_parameter(app_client: Any, params: dict[str, Any], name: str) -> None:
    sample(app_client, "listed")
    r = app_client.get("/api/samples", params=params)
    assert r.status_code == 422 and locs(r) == [["query", name]], r.text


def test_limit_and_offset_page_through_the_samples_in_id_order(app_client: Any) -> None:
    ids = [sample(app_client, f"page-{i}")["id"] for i in range(5)]
    assert [s["id"] for s in app_client.get("/api/samples", params={"limit": 2}).json()] == ids[:2]
    assert [s["id"] for s in app_client.get("/api/samples", params={"limit": 2, "offset": 2}).json()] == ids[2:4]
    assert [s["id"] for s in app_client.get("/api/samples", params={"offset": 4}).json()] == ids[4:]
    assert app_client.get("/api/samples", params={"offset": 5}).json() == []


def test_sample_queries_and_their_runs(app_client: Any) -> None:
    c = app_client
    a = sample(c, "MTT-2024-01", species="mouse", tissue="tail tendon", diameter_nm=150, length_um=40)
    b = sample(c, "RAT-achilles-7", species="rat", tissue="Achilles tendon", diameter_nm=300, length_um=55)
    d = sample(c, "mtt-2024-02", species="Mouse", tissue="skin", diameter_nm=250)

    def ids(**params: Any) -> list[int]:
        r = c.get("/api/samples", params=params)
        assert r.status_code == 200, r.text
        return [s["id"] for s in r.json()]

    assert ids() == [a["id"], b["id"], d["id"]]
    assert ids(label="mtt-2024") == [a["id"], d["id"]]  # substring, any case
    assert ids(label="achilles") == [b["id"]]
    assert ids(label="nothing like it") == []
    assert ids(species="mouse") == [a["id"], d["id"]]
    assert ids(tissue="achilles tendon") == [b["id"]]
    assert ids(diameter_min_nm=200) == [b["id"], d["id"]]
    assert ids(diameter_min_nm=140, diameter_max_nm=260) == [a["id"], d["id"]]
    assert ids(diameter_max_nm=149) == []
    assert ids(label="%") == []  # a wildcard character is matched literally
    assert ids(label="_") == []

    run = c.post("/api/runs", json={"sample_id": a["id"], "protocol": step(preload_uN=0.2, step_uN=0.5, step_at_s=0.5,
                                                                           duration_s=1.0)}).json()
    run = wait_status(c, run["id"], FINISHED)
    assert run["status"] == "completed", run["failure_reason"]
    creep = {"kind": "creep", "preload_uN": 0.1, "preload_s": 0.2, "hold_uN": 0.8, "ramp_s": 0.05, "hold_s": 0.5}
    run2 = c.post("/api/runs", json={"sample_id": b["id"], "protocol": creep}).json()
    run2 = wait_status(c, run2["id"], FINISHED)
    assert run2["status"] == "completed", run2["failure_reason"]

    assert ids(has_run_kind="step") == [a["id"]]
    assert ids(has_run_kind="creep") == [b["id"]]
    assert ids(has_run_kind="dma") == []
    assert ids(has_run_kind="step", species="rat") == []
    assert [s["run_count"] for s in c.get("/api/samples").json()] == [1, 1, 0]

    detail = c.get(f"/api/samples/{a['id']}").json()
    assert [r["id"] for r in detail["runs"]] == [run["id"]]
    summary = detail["runs"][0]
    assert summary["kind"] == "step" and summary["status"] == "completed"
    assert summary["stored_ticks"] == 1000 + run["rig"]["approach"]["ticks"]  # the gentle start, then 1 s of step
    step_results = run["results"]["analysis"]["metrics"]
    assert summary["key_results"]["rise_time_s"] == step_results["rise_time_s"]
    assert summary["key_results"]["overshoot_uN"] == step_results["overshoot_n"] * 1e6  # raw, against the command
    assert summary["key_results"]["settling_time_s"] == step_results["settling_time_s"]
    assert summary["key_results"]["settling_band_uN"] == step_results["settling_band_n"] * 1e6
    assert summary["key_results"]["smoothed_overshoot_uN"] == step_results["smoothed"]["overshoot_n"] * 1e6
    assert summary["key_results"]["max_force_uN"] == run["results"]["max_force_n"] * 1e6
    detail_b = c.get(f"/api/samples/{b['id']}").json()
    assert detail_b["runs"][0]["key_results"]["hold_force_mean_uN"] == run2["results"]["analysis"]["hold_force_mean_n"] * 1e6
    assert c.get(f"/api/samples/{d['id']}").json()["runs"] == []
    # Runs filter by sample and kind too.
    assert [r["id"] for r in c.get("/api/runs", params={"sample_id": b["id"]}).json()] == [run2["id"]]
    assert [r["id"] for r in c.get("/api/runs", params={"kind": "step", "status": "completed"}).json()] == [run["id"]]


def test_a_sample_with_runs_cannot_be_deleted(app_client: Any) -> None:
    s = sample(app_client, "tested", length_um=50)
    run = app_client.post("/api/runs", json={"sample_id": s["id"], "protocol": step()}).json()
    wait_status(app_client, run["id"], FINISHED)
    before = stored(app_client)
    r = app_client.delete(f"/api/samples/{s['id']}")
    assert r.status_code == 409 and "'tested'" in r.json()["detail"] and "runs" in r.json()["detail"], r.text
    assert stored(app_client) == before
    assert app_client.get(f"/api/samples/{s['id']}").json()["run_count"] == 1
    assert app_client.get(f"/api/runs/{run['id']}").json()["sample_id"] == s["id"]


def test_a_sample_a_queue_names_cannot_be_deleted(app_client: Any) -> None:
    busy = sample(app_client, "on the rig", length_um=50)
    queued = sample(app_client, "queued", length_um=50)
    # A run by hand holds the rig, so the queue waits with its item pending and the sample has no run yet.
    run = app_client.post("/api/runs", json={"sample_id": busy["id"], "protocol": step(duration_s=20.0)}).json()
    try:
        q = app_client.post("/api/queue", json={"items": [{"sample_id": queued["id"], "protocol": step()}]})
        assert q.status_code == 201, q.text
        before = stored(app_client)
        r = app_client.delete(f"/api/samples/{queued['id']}")
        assert r.status_code == 409 and "queue" in r.json()["detail"], r.text
        assert app_client.post(f"/api/queue/{q.json()['id']}/cancel").status_code == 200
        # A cancelled queue still names the sample: still refused, still there.
        assert app_client.delete(f"/api/samples/{queued['id']}").status_code == 409
        assert app_client.get(f"/api/samples/{queued['id']}").status_code == 200
        assert stored(app_client)["samples"] == before["samples"] == 2
    finally:
        app_client.post(f"/api/runs/{run['id']}/abort")
    assert app_client.get(f"/api/runs/{run['id']}").json()["status"] == "aborted"


def test_unicode_labels_round_trip_and_are_searchable(db_app_client: Any) -> None:
    c = db_app_client
    labels = ["Kollagen-Fibrille µ-01", "试样 №2 (小鼠尾腱)", "фибрилла 🧬 3", "e\u0301 composed", "RTL \u05e2\u05d1\u05e8\u05d9\u05ea"]
    ids = []
    for label in labels:
        r = c.post("/api/samples", json={"label": label, "species": "mäuse", "length_um": 42.0, "notes": "a\tb\nc"})
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    for sid, label in zip(ids, labels):
        got = c.get(f"/api/samples/{sid}").json()
        assert got["label"] == label and got["notes"] == "a\tb\nc" and got["species"] == "mäuse"
    assert [s["label"] for s in c.get("/api/samples", params={"label": "KOLLAGEN"}).json()] == [labels[0]]
    assert [s["label"] for s in c.get("/api/samples", params={"label": "小鼠"}).json()] == [labels[1]]
    assert c.post("/api/samples", json={"label": labels[2]}).status_code == 409


def test_a_sample_without_a_trusted_identification_has_none_to_give(app_client: Any) -> None:
    s = sample(app_client, "never probed", length_um=50, diameter_nm=200)
    r = app_client.get(f"/api/samples/{s['id']}/identified")
    assert r.status_code == 404 and "'never probed'" in r.json()["detail"], r.text


# --- GET /api/samples/{id}/nominal ------------------------------------------------------------------------------

# Paper, Table 1: K_f 0.33 N/m, D_f 0.05 N·s/m, M_f 0.01 g; the sample's model keeps D_f/K_f and M_f/K_f.
PAPER_KF, PAPER_DF, PAPER_MF = 0.33, 0.05, 1e-5


def test_nominal_model_from_diameter_length_and_modulus(app_client: Any) -> None:
    c = app_client
    sid = sample(c, "N-1", diameter_nm=200, length_um=50)["id"]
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
    thick = sample(c, "N-2", diameter_nm=400, length_um=50)["id"]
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


def test_nominal_refuses_unknown_samples_missing_geometry_and_bad_moduli(app_client: Any) -> None:
    c = app_client
    assert c.get("/api/samples/4242/nominal").status_code == 404
    no_d = sample(c, "N-4", length_um=50)["id"]
    r = c.get(f"/api/samples/{no_d}/nominal")
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["path", "sample_id"] and "diameter_nm" in r.json()["detail"][0]["msg"]
    no_l = sample(c, "N-5", diameter_nm=200)["id"]
    r = c.get(f"/api/samples/{no_l}/nominal")
    assert r.status_code == 422 and "length_um" in r.json()["detail"][0]["msg"]
    ok = sample(c, "N-6", diameter_nm=200, length_um=50)["id"]
    for bad in ("0", "-5", "nan", "1e9"):
        r = c.get(f"/api/samples/{ok}/nominal", params={"modulus_MPa": bad})
        assert r.status_code == 422, bad
        assert r.json()["detail"][0]["loc"] == ["query", "modulus_MPa"]
    # A thick, short fibril at a high modulus is stiffer than any nominal the controller takes (K_f ≤ 1000 N/m).
    stiff = sample(c, "N-7", diameter_nm=100_000, length_um=1)["id"]
    r = c.get(f"/api/samples/{stiff}/nominal", params={"modulus_MPa": 100_000})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["query", "modulus_MPa"] and "kf_n_per_m" in r.json()["detail"][0]["msg"]
