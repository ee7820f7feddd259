"""`auto` in the console: the default on the realistic twin, planned, admitted and reported; refused on the paper's twin."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fibril_runs import add_sample as _sample

from app.console import Console
from app.errors import Unprocessable
from app.protocols import StepProtocol
from app.runs.state import RunStatus
from app.settings import Settings
from app.storage.models import Run
from controller import ControllerKind, ControllerSettings
from hardware.sim import SimulatedRig, TwinParams


def _console(tmp_path: Path, rig: SimulatedRig | None = None) -> Console:
    c = Console(Settings(data_dir=tmp_path, viser_enabled=False, loop_process=False, watchdog_s=0.25), rig=rig)
    c.start()
    return c



def _wait_end(c: Console, run_id: int, timeout: float = 30.0) -> Run:
    assert c.sessions is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with c.sessions() as s:
            run = s.get(Run, run_id)
            assert run is not None
            if RunStatus(run.status).finished:
                return run
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not end")


def test_the_console_defaults_to_the_realistic_twin_and_auto() -> None:
    assert Settings().twin_model == "realistic"
    assert ControllerSettings().kind is ControllerKind.AUTO


def test_auto_runs_a_step_on_the_realistic_twin_and_stores_its_identification(tmp_path: Path) -> None:
    c = _console(tmp_path)
    try:
        assert c.manager is not None
        sid = _sample(c)
        step = StepProtocol(preload_uN=0.11, step_uN=0.19, step_at_s=1.0, duration_s=1.5)
        run = _wait_end(c, c.manager.start(sid, step, None, ControllerSettings()))
        assert run.status == "completed", run.failure_reason
        assert run.controller_kind == "auto"
        # The planner put the probe inside the preload hold and the prior at the sample's stiff end.
        assert 0 < run.controller["auto"]["probe_at_s"] < 1.0  # type: ignore[index]
        assert run.rig["admission"]["worst_overshoot_pct"] is not None  # type: ignore[index]
        report = run.results["controller"]  # type: ignore[index]
        ident = report["identification"]
        assert ident is not None and ident["series_stiffness_n_per_m"] > 0
        assert report["phase"] in ("identified", "identified upper bound (not trusted)", "prior (identification not trusted)")
        # The paper's MEC with its own nominal is predicted to overshoot this fibril far past 10 %: refused.
        with pytest.raises(Unprocessable, match="overshoot.*auto"):
            c.manager.start(sid, step, None, ControllerSettings(kind=ControllerKind.TWO_DOF_MEC))
    finally:
        c.stop()


def test_on_the_papers_twin_auto_gives_way_to_the_papers_mec(tmp_path: Path) -> None:
    c = _console(tmp_path, SimulatedRig(TwinParams(fibril_model="paper")))
    try:
        assert c.manager is not None
        sid = _sample(c)
        step = StepProtocol(step_at_s=0.3, duration_s=0.6)
        run = _wait_end(c, c.manager.start(sid, step, None, ControllerSettings(kind=ControllerKind.AUTO)))
        assert run.status == "completed" and run.controller_kind == "2dof-mec"
        assert "in place of auto" in run.rig["controller_note"]  # type: ignore[index]
    finally:
        c.stop()


def test_a_trusted_identification_is_offered_as_the_samples_nominal(tmp_path: Path) -> None:
    """Over HTTP in-process: a step under auto, then GET /api/samples/{id}/identified gives the probe's figures."""
    from fastapi.testclient import TestClient

    from app.api import create_app
    from hardware.sim.twin import SensorParams

    settings = Settings(data_dir=tmp_path, viser_enabled=False, loop_process=False, watchdog_s=0.25)
    quiet = TwinParams(fibril_model="realistic", sensors=SensorParams(force_noise_n=0.5e-9, position_noise_m=0.1e-9))
    console = Console(settings, rig=SimulatedRig(quiet))
    with TestClient(create_app(settings, console), base_url="http://127.0.0.1:8000") as http:
        sid = http.post("/api/samples", json={"label": "ID-1", "diameter_nm": 200, "length_um": 50}).json()["id"]
        assert http.get(f"/api/samples/{sid}/identified").status_code == 404
        r = http.post("/api/runs", json={"sample_id": sid, "protocol": {"kind": "step", "preload_uN": 0.11, "step_uN": 0.19,
                                                                          "step_at_s": 1.0, "duration_s": 1.3}})
        assert r.status_code == 201, r.text
        run = _wait_end(console, r.json()["id"])
        assert run.status == "completed", run.failure_reason
        body = http.get(f"/api/samples/{sid}/identified")
        assert body.status_code == 200, run.results["controller"]["identification"]["reason"]  # type: ignore[index]
        got = body.json()
        kf_true = 300e6 * 3.141592653589793 * (100e-9) ** 2 / 50e-6  # E·A/L0 of the twin's default fibril
        assert got["run_id"] == run.id
        assert got["fibril_stiffness_N_per_m"] == pytest.approx(kf_true, rel=0.05)
        assert got["nominal"]["kf_n_per_m"] == pytest.approx(got["fibril_stiffness_N_per_m"])
