"""Property-based fuzzing of the running console's OpenAPI schema with Schemathesis (all four phases).

A real `fibril serve` with an API token (reads protected too, the strictest setting) on the twin; Schemathesis
sends the token and checks every answer: no 5xx, every body matches its declared schema, and an operation that
declares the token really refuses requests without it. Examples, boundary values (coverage), random and
invalid data (fuzzing) and linked call sequences (stateful: create a sample, start a run on it, abort it...)
are bounded by `FIBRIL_FUZZ_EXAMPLES` per operation and seeded, so a run is reproducible. The report, with
the count of examples per operation and phase, goes to artifacts/fuzz-api/.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from conftest import BACKENDS, ROOT, ServerProcess, fresh_database, start_server

TOKEN = "fuzz-token-0123456789"
EXAMPLES = int(os.environ.get("FIBRIL_FUZZ_EXAMPLES", "30"))
SEED = int(os.environ.get("FIBRIL_FUZZ_SEED", "20261213"))
CHECKS = "not_a_server_error,response_schema_conformance,ignored_auth"
REPORT_DIR = ROOT / "artifacts" / "fuzz-api"


@pytest.fixture(scope="module", params=BACKENDS)
def srv(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """A console with a token, some samples with lengths and a saved short protocol, so runs can start."""
    data = tmp_path_factory.mktemp("fuzz") / "data"
    with fresh_database(getattr(request, "param", "sqlite"), data) as url:
        s = start_server(data, {"FIBRIL_DATABASE_URL": url, "FIBRIL_API_TOKEN": TOKEN, "FIBRIL_PROTECT_READS": "true",
                                "FIBRIL_VISER_ENABLED": "false"})
        try:
            with s.client(headers={"Authorization": f"Bearer {TOKEN}"}) as c:
                for i in range(3):
                    r = c.post("/api/samples", json={"label": f"fuzz-{i}", "length_um": 50.0, "diameter_nm": 200.0})
                    assert r.status_code == 201, r.text
                r = c.post("/api/protocols", json={"name": "short step", "protocol": {
                    "kind": "step", "preload_uN": 0.1, "step_uN": 0.2, "step_at_s": 0.1, "duration_s": 0.3}})
                assert r.status_code == 201, r.text
            yield s
        finally:
            s.stop()


def _per_operation(report: dict[str, Any]) -> dict[str, dict[str, int]]:
    """Examples per operation and phase (answers accepted, rejected with 4xx, 404, 409), from the JSON report."""
    out: dict[str, dict[str, int]] = {}
    for op, phases in report.get("valid_rates", {}).items():
        out[op] = {phase: sum(counts.values()) for phase, counts in phases.items()}
    return out


def test_schemathesis_finds_no_server_error_and_no_schema_violation(srv: ServerProcess, request: pytest.FixtureRequest) -> None:
    backend = getattr(getattr(request.node, "callspec", None), "id", "sqlite") or "sqlite"
    out_dir = REPORT_DIR / backend
    out_dir.mkdir(parents=True, exist_ok=True)
    json_report = out_dir / "schemathesis.json"
    json_report.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "schemathesis.cli", "run", f"{srv.url}/openapi.json",
           "--checks", CHECKS, "--max-examples", str(EXAMPLES), "--seed", str(SEED), "--workers", "1",
           "--continue-on-failure", "--request-timeout", "15", "--generation-database", "none", "--no-color",
           "--header", f"Authorization: Bearer {TOKEN}",
           "--report", "json,junit", "--report-json-path", str(json_report),
           "--report-junit-path", str(out_dir / "junit.xml")]
    done = subprocess.run(cmd, cwd=out_dir, capture_output=True, text=True, timeout=600)
    (out_dir / "output.txt").write_text(done.stdout + done.stderr)
    report = json.loads(json_report.read_text())

    counts = _per_operation(report)
    summary = {"backend": backend, "seed": SEED, "max_examples": EXAMPLES, "checks": CHECKS.split(","),
               "exit_code": done.returncode, "running_time_s": report["running_time"],
               "test_cases": report["test_cases"], "operations": report["operations"],
               "phases": {k: v["status"] for k, v in report["phases"].items()},
               "failures": report["failures"], "errors": report["errors"], "examples_per_operation": counts}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    lines = [f"Schemathesis on {backend}: {report['test_cases']['generated']} cases, seed {SEED}, "
             f"{report['running_time']:.1f} s, exit {done.returncode}"]
    lines += [f"  {op:<42} " + "  ".join(f"{p} {n:>4}" for p, n in sorted(ph.items())) for op, ph in sorted(counts.items())]
    (out_dir / "summary.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    assert report["failures"] == [] and report["errors"] == [], done.stdout[-20000:]
    assert done.returncode == 0, done.stdout[-20000:]
    ops = report["operations"]
    assert ops["tested"] == ops["selected"] == ops["total"] and ops["errored"] == 0, ops
    assert {v["status"] for v in report["phases"].values()} <= {"success", "skip"}, report["phases"]
    assert report["phases"]["coverage"]["status"] == report["phases"]["fuzzing"]["status"] == "success"
    # Every operation was really exercised (not just loaded): answers counted in the coverage and fuzzing phases.
    for op, phases in counts.items():
        assert phases.get("coverage", 0) + phases.get("fuzzing", 0) >= 1, op
    assert len(counts) == ops["total"], sorted(counts)
    assert report["test_cases"]["generated"] >= 10 * ops["total"]
