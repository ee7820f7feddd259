"""`fibril simulate`: JSON document shape and nulls, tables, CSV of every tick, PNG figures."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli import main
from app.simulation import StepExperiment, simulate
from controller import ControllerKind

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
METRIC_KEYS = {
    "overshoot_uN", "overshoot_pct", "rise_time_s", "settling_time_s", "settling_band_uN", "noise_std_nN",
    "steady_state_error_uN", "smoothed", "transient", "steady", "iae_uN_s",
}
SMOOTHED_KEYS = {"window_ms", "overshoot_uN", "overshoot_pct", "settling_time_2pct_s", "settling_time_5pct_s"}
WINDOW_KEYS = {"mean_abs_error_uN", "variance_uN2"}
SHORT = ["--duration", "1.0", "--step-at", "0.5"]


def _json(capsys: pytest.CaptureFixture[str], *args: str) -> dict:  # type: ignore[type-arg]
    assert main(["simulate", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_document_shape(capsys: pytest.CaptureFixture[str]) -> None:
    doc = _json(capsys, *SHORT)
    assert set(doc) == {"runs"}
    assert [r["controller"] for r in doc["runs"]] == ["fb", "2dof", "2dof-mec"]  # default: all
    for run in doc["runs"]:
        assert set(run) == {"controller", "model_error", "metrics"}
        assert run["model_error"] == 0.0
        m = run["metrics"]
        assert set(m) == METRIC_KEYS
        assert set(m["transient"]) == WINDOW_KEYS and set(m["steady"]) == WINDOW_KEYS
        assert set(m["smoothed"]) == SMOOTHED_KEYS
        for key in METRIC_KEYS - {"transient", "steady", "smoothed"}:
            assert m[key] is None or isinstance(m[key], float)
        for key in SMOOTHED_KEYS:
            assert m["smoothed"][key] is None or isinstance(m["smoothed"][key], float)
        assert m["smoothed"]["window_ms"] == pytest.approx(11.0)  # 11 ticks of 1 ms
        assert m["settling_band_uN"] == pytest.approx(0.025)  # 5 % of 0.5 µN > 3σ of 3 nN


def test_json_is_in_display_units_and_matches_the_simulation(capsys: pytest.CaptureFixture[str]) -> None:
    doc = _json(capsys, *SHORT, "--controller", "2dof-mec", "--model-error", "0.2", "--seed", "3",
                "--step-uN", "0.8", "--preload-uN", "0.2", "--noise-nN", "5")
    (run,) = doc["runs"]
    assert run["controller"] == "2dof-mec" and run["model_error"] == 0.2
    exp = StepExperiment(controller=ControllerKind.TWO_DOF_MEC, model_error=0.2, seed=3, duration_s=1.0, step_at_s=0.5,
                         step_n=0.8e-6, preload_n=0.2e-6, force_noise_n=5e-9)
    m = simulate(exp).metrics
    got = run["metrics"]
    assert got["overshoot_uN"] == pytest.approx(m.overshoot_n * 1e6, rel=1e-12)  # type: ignore[operator]
    assert got["overshoot_pct"] == pytest.approx(m.overshoot_pct, rel=1e-12)
    assert got["settling_time_s"] == pytest.approx(m.settling_time_s, rel=1e-12)
    assert got["settling_band_uN"] == pytest.approx(m.settling_band_n * 1e6, rel=1e-12)
    assert got["noise_std_nN"] == pytest.approx(m.noise_std_n * 1e9, rel=1e-12)
    assert got["smoothed"]["overshoot_uN"] == pytest.approx(m.smoothed.overshoot_n * 1e6, rel=1e-12)  # type: ignore[operator]
    assert got["smoothed"]["settling_time_5pct_s"] == pytest.approx(m.smoothed.settling_time_5pct_s, rel=1e-12)
    assert got["smoothed"]["window_ms"] == pytest.approx(m.smoothed.window_s * 1e3, rel=1e-12)
    # Raw against the command: the feed-forward's spike is above what the 10 ms average shows.
    assert got["overshoot_uN"] > got["smoothed"]["overshoot_uN"]
    assert got["steady_state_error_uN"] == pytest.approx(m.steady_state_error_n * 1e6, rel=1e-12)
    assert got["transient"]["variance_uN2"] == pytest.approx(m.transient.variance_n2 * 1e12, rel=1e-12)
    assert got["steady"]["mean_abs_error_uN"] == pytest.approx(m.steady.mean_abs_error_n * 1e6, rel=1e-12)
    assert got["iae_uN_s"] == pytest.approx(m.iae_n_s * 1e6, rel=1e-12)
    assert got["rise_time_s"] == pytest.approx(m.rise_time_s, rel=1e-12)
    # The knobs reached the twin: a different seed or noise gives different figures.
    other = _json(capsys, *SHORT, "--controller", "2dof-mec", "--model-error", "0.2", "--seed", "4",
                  "--step-uN", "0.8", "--preload-uN", "0.2", "--noise-nN", "5")
    assert other["runs"][0]["metrics"]["steady"] != got["steady"]


def test_a_response_that_never_settles_reports_null(capsys: pytest.CaptureFixture[str]) -> None:
    """FB only is still 0.26 µN short of the command 0.5 s after the step: no settling time, null, not a number."""
    m = _json(capsys, "--controller", "fb", *SHORT)["runs"][0]["metrics"]
    assert m["settling_time_s"] is None
    assert m["steady_state_error_uN"] > m["settling_band_uN"]
    # Around its own final value the smoothed 5 % figure calls that settled.
    assert isinstance(m["smoothed"]["settling_time_5pct_s"], float)


def test_noise_sets_the_band_and_the_smoothed_bands_never_settle(capsys: pytest.CaptureFixture[str]) -> None:
    """Force noise of 200 nN: the raw band is 3σ (> the step itself); the smoothed 2 % and 5 % bands stay null."""
    m = _json(capsys, "--controller", "2dof-mec", "--noise-nN", "200", *SHORT)["runs"][0]["metrics"]
    assert m["noise_std_nN"] > 150  # the pre-step estimate (the loop feeds some of the noise back: above 200)
    assert m["settling_band_uN"] == pytest.approx(3 * m["noise_std_nN"] * 1e-3, rel=1e-12)
    assert isinstance(m["settling_time_s"], float)
    assert m["smoothed"]["settling_time_2pct_s"] is None and m["smoothed"]["settling_time_5pct_s"] is None
    assert isinstance(m["overshoot_uN"], float)


def test_paper_json_has_both_cases(capsys: pytest.CaptureFixture[str]) -> None:
    doc = _json(capsys, "--paper", *SHORT)
    assert [(r["controller"], r["model_error"]) for r in doc["runs"]] == [
        (k.value, me) for me in (0.0, 0.2) for k in ControllerKind if k.is_paper
    ]


def test_table_names_every_controller_and_unit(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", *SHORT]) == 0
    out = capsys.readouterr().out
    for text in ("FB only", "2-DOF w/o MEC", "2-DOF w/ MEC", "[µN]", "[µN²]", "[s]", "overshoot vs cmd", "± band",
                 "overshoot (10 ms avg)", "settle 2%", "transient"):
        assert text in out
    # The band each row's settling time is measured in: 5 % of 0.5 µN.
    head = out.splitlines()
    first = next(i for i, line in enumerate(head) if "overshoot vs cmd" in line)
    assert all(row.split()[-3] == "0.025" for row in head[first + 2:first + 5])


def test_paper_table_shows_both_cases(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--paper", *SHORT]) == 0
    out = capsys.readouterr().out
    assert "Case 1 (model error 0%)" in out and "Case 2 (model error 20%)" in out
    assert out.count("2-DOF w/ MEC") == 6  # three tables per case


def test_csv_holds_every_tick_of_every_controller(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "ticks.csv"
    assert main(["simulate", *SHORT, "--csv", str(path)]) == 0
    capsys.readouterr()
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 3 * 1000
    header = list(rows[0])
    assert header[:2] == ["controller", "model_error"]
    assert {"t_s", "f_cmd_uN", "f_uN", "x_p_cmd_um", "x_p_um", "strain", "x_ff_um", "x_fb_um", "f_cmp_uN"} <= set(header)
    mec = [r for r in rows if r["controller"] == "2dof-mec"]
    assert [int(r["seq"]) for r in mec] == list(range(1000))
    ref = simulate(StepExperiment(controller=ControllerKind.TWO_DOF_MEC, duration_s=1.0, step_at_s=0.5))
    for k in (0, 499, 500, 999):
        assert float(mec[k]["t_s"]) == pytest.approx(ref.column("t_s")[k], abs=1e-12)
        assert float(mec[k]["f_uN"]) == pytest.approx(ref.column("f_n")[k] * 1e6, rel=1e-12, abs=1e-15)
        assert float(mec[k]["x_p_um"]) == pytest.approx(ref.column("x_p_m")[k] * 1e6, rel=1e-12)


def test_plot_writes_a_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "step.png"
    assert main(["simulate", *SHORT, "--controller", "2dof", "--plot", str(path)]) == 0
    capsys.readouterr()
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000


def test_paper_plot_writes_one_png_per_case(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    prefix = tmp_path / "paper"
    assert main(["simulate", "--paper", *SHORT, "--plot", str(prefix)]) == 0
    capsys.readouterr()
    for case in ("case1", "case2"):
        assert (tmp_path / f"paper-{case}.png").read_bytes().startswith(PNG_MAGIC)


@pytest.mark.parametrize(
    "args",
    [["--paper", "--controller", "fb"], ["--step-at", "3.999"], ["--duration", "-1"], ["--preload-uN", "-1"]],
)
def test_bad_settings_exit_with_a_message(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fibril simulate:")


def test_console_script_runs(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "fibril"
    out = subprocess.run([str(exe), "simulate", "--json", "--controller", "fb", *SHORT],
                         capture_output=True, text=True, timeout=120, check=True)
    assert json.loads(out.stdout)["runs"][0]["controller"] == "fb"


def test_missing_figures_become_none_in_the_document() -> None:
    from app.simulation import metrics_document
    from controller import SmoothedStepMetrics, StepMetrics, WindowError

    nan = float("nan")
    m = StepMetrics(step_n=1e-6, y_init_n=0.0, y_final_n=1e-6, overshoot_n=None, overshoot_pct=None, rise_time_s=None,
                    time_to_90pct_s=None, settling_time_s=None, settling_band_n=5e-8, noise_std_n=3e-9,
                    steady_state_error_n=2e-9, transient=WindowError(nan, nan), steady=WindowError(1e-9, 4e-18), iae_n_s=3e-9,
                    smoothed=SmoothedStepMetrics(window_s=0.011, overshoot_n=None, overshoot_pct=None,
                                                 settling_time_2pct_s=None, settling_time_5pct_s=0.25))
    doc = metrics_document(m)
    assert doc["overshoot_uN"] is None and doc["rise_time_s"] is None and doc["settling_time_s"] is None
    assert doc["transient"] == {"mean_abs_error_uN": None, "variance_uN2": None}
    assert doc["smoothed"] == {"window_ms": pytest.approx(11.0), "overshoot_uN": None, "overshoot_pct": None,
                               "settling_time_2pct_s": None, "settling_time_5pct_s": 0.25}
    assert doc["settling_band_uN"] == pytest.approx(0.05) and doc["noise_std_nN"] == pytest.approx(3.0)
    assert doc["steady"]["variance_uN2"] == pytest.approx(4e-6) and doc["iae_uN_s"] == pytest.approx(3e-3)
    assert doc["steady_state_error_uN"] == pytest.approx(2e-3)
    json.dumps(doc, allow_nan=False)
