"""The worked example examples/creep_three_loads.py runs (shortened) on the twin and plots J(t) from the database."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import httpx
import matplotlib.image
import numpy as np
import pytest

from conftest import ROOT, start_server

SERVER_ENV = {"FIBRIL_VISER_ENABLED": "false", "FIBRIL_WATCHDOG_S": "1.0"}
EXAMPLE = ROOT / "examples" / "creep_three_loads.py"
LABEL = "example-fibril"


def test_creep_three_loads_example_runs_and_plots(tmp_path: Path) -> None:
    srv = start_server(tmp_path / "data", SERVER_ENV)
    try:
        out_png = tmp_path / "plots" / "j.png"
        env = {**os.environ, "FIBRIL_URL": srv.url, "FIBRIL_EXAMPLE_SHORT": "1"}
        env.pop("FIBRIL_API_TOKEN", None)
        r = subprocess.run([sys.executable, str(EXAMPLE), "--sample", LABEL, "--out", str(out_png)], cwd=tmp_path,
                           env=env, capture_output=True, text=True, timeout=240)
        assert r.returncode == 0, r.stdout + r.stderr

        # The plot: a real PNG of the size the script asks for (6 x 4 in at 100 dpi).
        assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = matplotlib.image.imread(out_png)
        assert img.shape[:2] == (400, 600)
        assert float(np.std(img[..., :3])) > 0.05  # not a blank canvas

        with httpx.Client(base_url=srv.url, timeout=10) as c:
            sample = next(s for s in c.get("/api/samples").json() if s["label"] == LABEL)
            runs = sorted(c.get("/api/runs", params={"sample_id": sample["id"]}).json(), key=lambda x: x["id"])
            # Three creep runs at the three hold forces, in order, all complete, as one queue.
            assert [(x["kind"], x["status"], x["protocol"]["hold_uN"]) for x in runs] == [
                ("creep", "completed", 0.5), ("creep", "completed", 1.0), ("creep", "completed", 1.5)]
            queue = c.get("/api/queue").json()[0]
            assert [i["run_id"] for i in queue["items"]] == [x["id"] for x in runs] and queue["status"] == "completed"
            exports = {x["id"]: c.get(f"/api/runs/{x['id']}/data", params={"format": "csv"}).text for x in runs}

        # The curves it wrote agree with J = strain / (mean hold force / (π d²/4)) recomputed here from the CSV export.
        curves: dict[int, list[list[float]]] = defaultdict(list)
        with open(out_png.with_suffix(".csv")) as fh:
            for row in csv.DictReader(fh):
                curves[int(row["run_id"])].append([float(row["t_s"]), float(row["J_per_GPa"]), float(row["stress_MPa"])])
        area_m2 = math.pi * (sample["diameter_nm"] * 1e-9) ** 2 / 4
        for run in runs:
            p = run["protocol"]
            rows = list(csv.DictReader(x for x in exports[run["id"]].splitlines() if not x.startswith("#")))
            t = np.array([float(x["t_s"]) for x in rows])
            f = np.array([float(x["f_uN"]) for x in rows]) * 1e-6
            strain = np.array([float(x["strain"]) for x in rows])
            hold = (t >= p["preload_s"] + p["ramp_s"]) & (t < p["preload_s"] + p["ramp_s"] + p["hold_s"])
            stress = float(np.mean(f[hold])) / area_m2
            got = np.array(curves[run["id"]])
            assert got.shape[0] == int(np.count_nonzero(hold)) > 0
            np.testing.assert_allclose(got[:, 0], t[hold] - (p["preload_s"] + p["ramp_s"] / 2), atol=2e-6)
            np.testing.assert_allclose(got[:, 1], strain[hold] / stress * 1e9, rtol=1e-6)
            np.testing.assert_allclose(got[:, 2], stress / 1e6, rtol=1e-6)
            assert stress == pytest.approx(p["hold_uN"] * 1e-6 / area_m2, rel=0.05)  # the rig held the force asked for
            assert f"run {run['id']}: hold {p['hold_uN']:g} µN" in r.stdout
    finally:
        srv.stop()
