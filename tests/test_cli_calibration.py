"""`fibril calibration add|list` and the check `fibril serve` makes before starting a hardware rig."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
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


def _ramp_csv(path: Path, invols: float, contact: bool = True) -> None:
    import numpy as np

    rng = np.random.default_rng(4)
    x = np.linspace(0.0, 3e-6, 300)
    v = 0.02 + (np.clip(x - 1e-6, 0.0, None) / invols if contact else 0.0) + rng.normal(0.0, 2e-3, x.size)
    path.write_text("x_p_m,volts\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(x.tolist(), v.tolist())))


def test_rig_invols_stores_a_new_selected_record_and_prints_the_change(tmp_path: Path) -> None:
    data = tmp_path / "data"
    rec = tmp_path / "cal.json"
    # 4.2 N/m with 2 uN/V: the record implies InvOLS = 476.2 nm/V.
    rec.write_text(json.dumps(RECORD))
    assert _fibril("calibration", "add", str(rec), "--select", "--data-dir", str(data)).returncode == 0
    ramp = tmp_path / "ramp.csv"
    _ramp_csv(ramp, 500e-9)
    env = {"FIBRIL_RIG_NAME": "rig A"}
    dry = _fibril("rig", "invols", str(ramp), "--dry-run", "--data-dir", str(data), env=env)
    assert dry.returncode == 0, dry.stderr
    fitted = float(re.match(r"InvOLS ([\d.]+) ± ", dry.stdout).group(1))  # type: ignore[union-attr]
    assert fitted == pytest.approx(500.0, rel=0.002)
    m = re.search(r"previous InvOLS 476.19 nm/V \(calibration 1, implied by force sensitivity / K_eff\): change ([+-][\d.]+) %",
                  dry.stdout)
    assert m is not None, dry.stdout
    assert float(m.group(1)) == pytest.approx(100 * (fitted / (2e-6 / 4.2 * 1e9) - 1), abs=0.01)
    assert "calibration 2" not in dry.stdout
    r = _fibril("rig", "invols", str(ramp), "--measured-on", "2026-04-02", "--data-dir", str(data), env=env)
    assert r.returncode == 0, r.stderr
    assert "calibration 2 for rig 'rig A' (2026-04-02), derived from 1, selected" in r.stdout
    m = re.search(r"force sensitivity ([\d.]+) uN/V \(was 2 uN/V\), u\(F\)/F = ([\d.]+) %", r.stdout)
    assert m is not None, r.stdout
    assert float(m.group(1)) == pytest.approx(4.2 * fitted * 1e-3, rel=1e-4)  # K_c [N/m] × InvOLS [nm/V] → uN/V
    assert float(m.group(2)) == pytest.approx(100 * 0.1 / 4.2, abs=0.05)  # K_c's 2.4 % dominates the fit's 0.01 %
    listed = _fibril("calibration", "list", "--data-dir", str(data)).stdout.splitlines()
    assert listed[0].startswith("*    2") and listed[1].startswith("     1")
    assert f"InvOLS {fitted:.4g} nm/V" in listed[0] and "InvOLS" not in listed[1]
    # Again on the new record: the previous InvOLS is now the record's own.
    again = _fibril("rig", "invols", str(ramp), "--dry-run", "--rig-name", "rig A", "--data-dir", str(data))
    m = re.search(r"\(calibration 2\): change ([+-][\d.e-]+) %", again.stdout)
    assert m is not None and abs(float(m.group(1))) < 0.01, again.stdout


def test_rig_invols_refuses_a_ramp_without_contact_and_a_bad_file(tmp_path: Path) -> None:
    data = tmp_path / "data"
    rec = tmp_path / "cal.json"
    rec.write_text(json.dumps(RECORD))
    assert _fibril("calibration", "add", str(rec), "--select", "--data-dir", str(data)).returncode == 0
    flat = tmp_path / "flat.csv"
    _ramp_csv(flat, 500e-9, contact=False)
    r = _fibril("rig", "invols", str(flat), "--calibration", "1", "--data-dir", str(data))
    assert r.returncode == 1 and "no InvOLS from" in r.stderr and "no clear contact" in r.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("position,volts\n0,0\n")
    r = _fibril("rig", "invols", str(bad), "--data-dir", str(data))
    assert r.returncode == 2 and "must name x_p_m and volts" in r.stderr and "Traceback" not in r.stderr
    assert _fibril("calibration", "list", "--data-dir", str(data)).stdout.count("\n") == 1
