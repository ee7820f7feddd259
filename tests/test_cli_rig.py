"""`fibril rig check` on the twin and on the GCS backend against the controller simulator."""

from __future__ import annotations

import datetime
import json
import re
import socket
from pathlib import Path

import pytest
from gcs_simulator import GcsSimulator

from app.cli import main
from hardware.calibration import Calibration

CAL = Calibration(
    rig_name="bench rig",
    calibrated_on=datetime.date(2026, 3, 1),
    kc_n_per_m=5.0,
    kc_uncertainty_n_per_m=0.2,
    kc_method="thermal tune",
    force_sensitivity_n_per_v=2e-6,
    force_offset_v=0.05,
    travel_max_m=80e-6,
)


@pytest.fixture
def cal_file(tmp_path: Path) -> Path:
    p = tmp_path / "cal.json"
    p.write_text(CAL.model_dump_json())
    return p


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict[str, object]]:
    code = main(["rig", "check", *args, "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_check_on_the_twin_reports_timing_and_is_ready(capsys: pytest.CaptureFixture[str]) -> None:
    code, report = run_json(capsys, "--backend", "sim", "--ticks", "50")
    assert code == 0 and report["ok"] is True
    assert report["link"]["ticks"] == 50  # type: ignore[index]
    assert len(report["readings"]) == 5  # type: ignore[arg-type]


def test_check_on_a_gcs_controller_reports_controller_link_and_calibration(
    capsys: pytest.CaptureFixture[str], cal_file: Path
) -> None:
    settings = cal_file.with_name("gcs.json")
    settings.write_text('{"link_budget": 1.0}')  # 100 ms per tick: passes on a loaded test machine too
    with GcsSimulator(position_um=30.0, analog_input=lambda x_um: 0.05 + 0.1 * (x_um - 10.0)) as sim:
        code, report = run_json(
            capsys, "--backend", "gcs", "--host", "127.0.0.1", "--port", str(sim.port), "--settings", str(settings),
            "--calibration", str(cal_file), "--period-s", "0.1", "--ticks", "20",
        )
        assert sim.position_um == pytest.approx(30.0)  # held where it was
    assert code == 0, report["problem"]
    d = report["describe"]
    assert "E-709" in d["controller"]  # type: ignore[index]
    assert d["calibration"] == CAL.model_dump(mode="json")  # type: ignore[index]
    assert report["link"]["ticks"] == 20  # type: ignore[index]
    first = report["readings"][0]  # type: ignore[index]
    assert first["position_um"] == pytest.approx(30.0)
    assert first["force_uN"] == pytest.approx(4.0)  # (2.05 − 0.05) V × 2 µN/V


def test_check_refuses_a_slow_link_and_says_why(capsys: pytest.CaptureFixture[str], cal_file: Path) -> None:
    with GcsSimulator() as sim:
        sim.reply_delay_s = 2e-3
        code = main([
            "rig", "check", "--backend", "gcs", "--host", "127.0.0.1", "--port", str(sim.port),
            "--calibration", str(cal_file), "--ticks", "10",
        ])
    out = capsys.readouterr().out
    assert code == 1
    assert "NOT READY: the GCS link (tcp 127.0.0.1" in out
    assert "too slow for a 1000 Hz loop" in out
    assert "calibration: bench rig calibrated 2026-03-01: Kc = 5 ± 0.2 N/m (thermal tune)" in out
    # the rate it can keep: one round trip of 2 ms a tick (POS? and TSP? in one write) within half the period
    m = re.search(r"fastest loop on this link: a period of ([0-9.]+) ms \(([0-9]+) Hz\)", out)
    assert m is not None, out
    assert float(m.group(1)) >= 4.0 and int(m.group(2)) == round(1000 / float(m.group(1)))
    assert "this link keeps up with a period of" in out


def test_check_needs_a_calibration_for_real_rigs() -> None:
    with pytest.raises(SystemExit, match="needs --calibration"):
        main(["rig", "check", "--backend", "gcs", "--host", "127.0.0.1"])


def test_unreachable_controller_is_not_ready(capsys: pytest.CaptureFixture[str], cal_file: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        code, report = run_json(capsys, "--backend", "gcs", "--host", "127.0.0.1", "--port", str(port),
                                "--calibration", str(cal_file))
    assert code == 1
    assert "cannot reach the GCS controller" in str(report["problem"])


def test_check_over_rs232_refuses_1_khz_and_gives_the_rate_the_wire_allows(
    capsys: pytest.CaptureFixture[str], cal_file: Path
) -> None:
    """An E-709 on RS-232 at 115200 Bd (the simulator on a pseudo-terminal, 10 bits a byte both ways): one tick's
    bytes alone take 4.9 ms, so 1 kHz is refused, and the fastest period it names is at least twice that."""
    lines = ["POS? 1\nTSP? 2\n", "1=30.0000000\n", "2=2.0500000\n", "MOV 1 30.0000000\n"]
    wire_s = sum(len(s) for s in lines) * 10 / 115200
    sim = GcsSimulator(model="E-709", position_um=30.0, analog_input=lambda x_um: 0.05 + 0.1 * (x_um - 10.0))
    path = sim.start_serial(115200)
    try:
        code, report = run_json(capsys, "--backend", "gcs", "--serial-port", path, "--calibration", str(cal_file),
                                "--ticks", "30")
    finally:
        sim.stop()
    assert code == 1 and "too slow for a 1000 Hz loop" in str(report["problem"])
    assert report["link"]["median_s"] >= 0.95 * wire_s  # type: ignore[index]
    assert report["fastest_period_s"] >= 2 * 0.95 * wire_s  # type: ignore[operator]
    assert "serial" in str(report["problem"]) and "115200 Bd" in str(report["problem"])
