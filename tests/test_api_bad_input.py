"""Bad input on any endpoint gets a 4xx that names the problem and stores nothing (in process, `db_app_client`).

Runs on SQLite, and on PostgreSQL too when FIBRIL_TEST_POSTGRES_URL is set (PostgreSQL refuses NUL characters
and 64-bit ids that SQLite would take, so both backends must give the same answers).
"""

from __future__ import annotations

from typing import Any

import orjson
from api_util import sample, stored


def _step(**kw: object) -> dict[str, object]:
    return {"kind": "step", "preload_uN": 0.1, "step_uN": 0.3, "step_at_s": 0.2, "duration_s": 0.5, **kw}


# (name, method, path, raw body or None, content type, expected status, text the answer must contain)
CASES: list[tuple[str, str, str, bytes | None, str, int, str]] = [
    ("malformed JSON", "POST", "/api/samples", b'{"label": ', "application/json", 422, "JSON decode error"),
    ("not an object", "POST", "/api/samples", b'[1, 2]', "application/json", 422, "valid dictionary"),
    ("wrong type", "POST", "/api/samples", b'{"label": 123}', "application/json", 422, '"label"'),
    ("unknown field", "POST", "/api/samples", b'{"label": "x", "colour": "red"}', "application/json", 422, "colour"),
    ("NaN length", "POST", "/api/samples", b'{"label": "x", "length_um": NaN}', "application/json", 422, "finite number"),
    ("infinite length", "POST", "/api/samples", b'{"label": "x", "length_um": 1e999}', "application/json", 422, "finite number"),
    ("-Infinity diameter", "POST", "/api/samples", b'{"label": "x", "diameter_nm": -Infinity}', "application/json", 422, "finite number"),
    ("zero length", "POST", "/api/samples", b'{"label": "x", "length_um": 0}', "application/json", 422, "greater than or equal to 1"),
    ("underflowing diameter", "POST", "/api/samples", b'{"label": "x", "diameter_nm": 5e-324}', "application/json", 422, "diameter_nm"),
    ("lone surrogate", "POST", "/api/samples", b'{"label": "\\ud800"}', "application/json", 422, "unicode"),
    ("NUL in label", "POST", "/api/samples", b'{"label": "a\\u0000b"}', "application/json", 422, "control characters"),
    ("escape in notes", "POST", "/api/samples", b'{"label": "x", "notes": "\\u001b[2J"}', "application/json", 422, "U+001B"),
    ("blank label", "POST", "/api/samples", b'{"label": "   "}', "application/json", 422, "blank"),
    ("label too long", "POST", "/api/samples", orjson.dumps({"label": "x" * 201}), "application/json", 422, "200 characters"),
    ("5000-digit number", "POST", "/api/samples", b'{"label": "x", "length_um": ' + b"9" * 5000 + b"}", "application/json", 400, "could not be parsed"),
    ("JSON sent as text/plain", "POST", "/api/samples", b'{"label": "x"}', "text/plain", 422, "valid dictionary"),
    ("id beyond 32 bits", "GET", "/api/samples/2147483648", None, "", 422, "less than or equal to 2147483647"),
    ("id beyond 64 bits", "GET", "/api/runs/99999999999999999999999", None, "", 422, "less than or equal"),
    ("negative id", "DELETE", "/api/protocols/-1", None, "", 422, "greater than or equal to 1"),
    ("id that is not a number", "GET", "/api/runs/abc/data", None, "", 422, "valid integer"),
    ("missing sample", "GET", "/api/samples/2147483647", None, "", 404, "does not exist"),
    ("missing run", "POST", "/api/runs/2147483647/abort", None, "", 404, "does not exist"),
    ("NaN query", "GET", "/api/samples?diameter_min_nm=nan", None, "", 422, "finite number"),
    ("NUL in query", "GET", "/api/samples?label=%00", None, "", 422, "control characters"),
    ("bad export format", "GET", "/api/runs/1/data?format=xlsx", None, "", 422, "'json' or 'parquet'"),
    ("negative duration", "POST", "/api/protocols", orjson.dumps({"name": "neg", "protocol": _step(duration_s=-1)}),
     "application/json", 422, "duration_s"),
    ("step after the end", "POST", "/api/protocols", orjson.dumps({"name": "late", "protocol": _step(step_at_s=9)}),
     "application/json", 422, "step_at_s must be before duration_s"),
    ("unknown protocol kind", "POST", "/api/protocols", orjson.dumps({"name": "k", "protocol": {"kind": "twist"}}),
     "application/json", 422, "step"),
    ("a label nested 800 deep", "POST", "/api/samples", b'{"label": ' + b"[" * 800 + b"]" * 800 + b"}",
     "application/json", 422, "valid string"),
    ("JSON nested 1000 deep", "POST", "/api/samples", b'{"label": ' + b"[" * 1000 + b"]" * 1000 + b"}",
     "application/json", 400, "nested too deeply"),
    ("creep of three days", "POST", "/api/protocols",
     orjson.dumps({"name": "long", "protocol": {"kind": "creep", "preload_s": 86400, "hold_s": 86400, "recovery_s": 86400}}),
     "application/json", 422, "the test would last 259200.1 s"),
    ("DMA frequencies out of order", "POST", "/api/protocols",
     orjson.dumps({"name": "sweep", "protocol": {"kind": "dma", "frequencies_hz": [10, 1, 1, 5]}}),
     "application/json", 422, "strictly increasing"),
    ("DMA frequency twice", "POST", "/api/runs",
     orjson.dumps({"sample_id": 1, "protocol": {"kind": "dma", "frequencies_hz": [1, 2, 2]}}),
     "application/json", 422, "value 3 (2 Hz) is not above value 2 (2 Hz)"),
    ("true as a sample id", "POST", "/api/runs", orjson.dumps({"sample_id": True, "protocol": _step()}),
     "application/json", 422, "not a boolean"),
    ("1.0 as a sample id", "POST", "/api/runs", orjson.dumps({"sample_id": 1.0, "protocol": _step()}),
     "application/json", 422, "valid integer"),
    ("true as a protocol id", "POST", "/api/runs", orjson.dumps({"sample_id": 1, "protocol_id": True}),
     "application/json", 422, "not a boolean"),
    ("true as a duration", "POST", "/api/runs", orjson.dumps({"sample_id": 1, "protocol": _step(duration_s=True)}),
     "application/json", 422, "not a boolean"),
    ("true as a gain", "POST", "/api/runs",
     orjson.dumps({"sample_id": 1, "protocol": _step(), "controller": {"kind": "fb", "gains": {"kp_m_per_n": True}}}),
     "application/json", 422, "not a boolean"),
    ("true as a length", "POST", "/api/samples", orjson.dumps({"label": "bool", "length_um": True}),
     "application/json", 422, "not a boolean"),
    ("false as a cycle count", "POST", "/api/protocols", orjson.dumps({"name": "c", "protocol": {"kind": "dma", "cycles": False}}),
     "application/json", 422, "not a boolean"),
    ("true as a frequency", "POST", "/api/protocols", orjson.dumps({"name": "f", "protocol": {"kind": "dma", "frequencies_hz": [True]}}),
     "application/json", 422, "not a boolean"),
    ("true as a queue item's sample", "POST", "/api/queue", orjson.dumps({"items": [{"sample_id": True, "protocol": _step()}]}),
     "application/json", 422, "not a boolean"),
    ("1 as stop_on_failure", "POST", "/api/queue",
     orjson.dumps({"items": [{"sample_id": 1, "protocol": _step()}], "stop_on_failure": 1}),
     "application/json", 422, "valid boolean"),
    ("true as K_c", "POST", "/api/calibrations",
     orjson.dumps({"rig_name": "twin", "calibrated_on": "2026-01-01", "kc_n_per_m": True, "kc_method": "thermal",
                   "force_sensitivity_n_per_v": 1e-6}),
     "application/json", 422, "not a boolean"),
]


def test_bad_input_answers_4xx_naming_the_problem(db_app_client: Any) -> None:
    c = db_app_client
    sample(c, "robust-base", length_um=50.0, diameter_nm=200.0)
    before = stored(c)
    for name, method, path, body, ctype, status, text in CASES:
        r = c.request(method, path, content=body, headers={"content-type": ctype} if ctype else {})
        assert r.status_code == status, (name, r.status_code, r.text[:300])
        assert r.headers["content-type"] == "application/json", name
        assert text in r.text, (name, r.text[:300])
    assert stored(c) == before, "nothing was stored"
    assert c.get("/api/health").json()["loop_alive"] is True


def test_whole_numbers_stay_numbers_for_float_fields(db_app_client: Any) -> None:
    c = db_app_client
    r = c.post("/api/protocols", json={"name": "ints", "protocol": {"kind": "step", "preload_uN": 0, "step_uN": 1,
                                                                     "step_at_s": 1, "duration_s": 2}})
    assert r.status_code == 201, r.text
    assert r.json()["protocol"]["duration_s"] == 2.0
    r = c.post("/api/protocols", json={"name": "day", "protocol": {"kind": "creep", "preload_s": 400, "hold_s": 85999.9}})
    assert r.status_code == 201, "a creep of just under 24 h in all is accepted"
