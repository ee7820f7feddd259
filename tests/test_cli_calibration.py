"""`fibril calibration add|list` and the check `fibril serve` makes before starting a hardware rig."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import ROOT, free_port

RECORD = {"rig_name": "rig A", "calibrated_on": "2026-03-01", "kc_n_per_m": 4.2, "kc_uncertainty_n_per_m": 0.1,
          "kc_method": "thermal tune", "force_sensitivity_n_per_v": 2e-6}


def _fibril(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, env={**os.environ, "FIBRIL_VISER_ENABLED": "false", **(env or {})})


def test_a_hardware_rig_needs_a_selected_record_and_its_settings_before_serving(tmp_path: Path) -> None:
    data = tmp_path / "data"
    env = {"FIBRIL_RIG_BACKEND": "gcs", "FIBRIL_RIG_NAME": "rig A", "FIBRIL_PORT": str(free_port())}
    r = _fibril("serve", "--data-dir", str(data), env=env)
    assert r.returncode == 1 and "no selected calibration record" in r.stderr and "fibril calibration add" in r.stderr
    assert "Traceback" not in r.stderr

    rec = tmp_path / "cal.json"
    rec.write_text(json.dumps(RECORD))
    added = _fibril("calibration", "add", str(rec), "--select", "--data-dir", str(data))
    assert added.returncode == 0 and "selected" in added.stdout
    listed = _fibril("calibration", "list", "--data-dir", str(data), "--rig-name", "rig A")
    assert listed.returncode == 0 and "*" in listed.stdout and "4.2" in listed.stdout

    r = _fibril("serve", "--data-dir", str(data), env=env)
    assert r.returncode == 1 and "FIBRIL_RIG_SETTINGS_FILE" in r.stderr


def test_a_bad_record_is_refused_with_its_fields_and_nothing_is_stored(tmp_path: Path) -> None:
    data = tmp_path / "data"
    rec = tmp_path / "bad.json"
    rec.write_text(json.dumps({**RECORD, "kc_n_per_m": -1, "calibrated_on": "yesterday"}))
    r = _fibril("calibration", "add", str(rec), "--data-dir", str(data))
    assert r.returncode == 2 and "kc_n_per_m" in r.stderr and "calibrated_on" in r.stderr
    listed = _fibril("calibration", "list", "--data-dir", str(data))
    assert listed.returncode == 0 and listed.stdout.strip() == ""
