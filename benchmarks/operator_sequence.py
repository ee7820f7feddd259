"""The operator's sequence on the realistic twin, through the REST API of a console in this process.

A 0.5 µN step, then unload, tare, find slack (against the twin plant's own slack position and
length), and a creep begun at 2.4 µN with a 0.3 µN preload (its approach ramp and outcome).
Prints each figure. Run: `PYTHONPATH=. .venv/bin/python benchmarks/operator_sequence.py` (about
half a minute).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from app.api import create_app
from app.settings import Settings


def main() -> None:
    data = Path(tempfile.mkdtemp(prefix="fibril-seq-"))
    settings = Settings(data_dir=data, loop_process=False, viser_enabled=False, twin_model="realistic")
    with TestClient(create_app(settings)) as c:
        console = c.app.state.console  # type: ignore[attr-defined]

        def wait_op() -> dict[str, Any]:
            while True:
                rig = c.get("/api/rig").json()["rig"]
                if rig["operation"] and rig["operation"]["status"] != "running" and rig["state"] == "idle":
                    return rig["operation"]  # type: ignore[no-any-return]
                time.sleep(0.02)

        def run(sid: int, protocol: dict[str, Any]) -> dict[str, Any]:
            rid = c.post("/api/runs", json={"sample_id": sid, "protocol": protocol}).json()["id"]
            while (r := c.get(f"/api/runs/{rid}").json())["status"] not in {"completed", "aborted", "failed"}:
                time.sleep(0.05)
            return r  # type: ignore[no-any-return]

        def forces(n: int = 100) -> list[float]:
            out = []
            for _ in range(n):
                out.append(c.get("/api/rig").json()["rig"]["force_uN"])
                time.sleep(0.01)
            return out

        sid = c.post("/api/samples", json={"label": "seq-200", "diameter_nm": 200, "length_um": 50}).json()["id"]
        step = run(sid, {"kind": "step", "preload_uN": 0.1, "step_uN": 0.4, "step_at_s": 0.3, "duration_s": 1.0})
        print(f"step: {step['status']}, approach {step['rig']['approach']['ticks']} ticks, "
              f"then at rest {statistics.mean(forces(20)):.4f} µN")
        t0 = time.monotonic()
        c.post("/api/rig/unload", json={})
        op = wait_op()
        f = forces()
        print(f"unload: {op['status']} in {time.monotonic() - t0:.2f} s ({op['result']['ticks']} ticks); "
              f"then mean {statistics.mean(f) * 1e3:.2f} nN, sd {statistics.stdev(f) * 1e3:.2f} nN "
              f"(the twin's noise: {console.rig.params.sensors.force_noise_n * 1e9:.1f} nN)")
        r = c.post("/api/rig/tare", json={}).json()["rig"]["operation"]["result"]
        f = forces()
        print(f"tare: offset {r['offset_uN'] * 1e3:.2f} nN (σ {r['std_uN'] * 1e3:.2f} nN, drift {r['drift_uN'] * 1e3:.2f} nN);"
              f" then mean {statistics.mean(f) * 1e3:.2f} nN")
        x0 = next(e for e in step["events"] if e["kind"] == "started")["data"]["x_p0_m"] * 1e6
        t0 = time.monotonic()
        c.post(f"/api/samples/{sid}/find-slack", json={"length_at_um": x0})
        op = wait_op()
        plant = console.rig.plant
        true_x = (plant.s0 + plant.length_m * plant.rest_strain) * 1e6
        true_l = plant.length_m * (1 + plant.rest_strain) * 1e6
        res = op["result"]
        print(f"find slack: {op['status']} in {time.monotonic() - t0:.1f} s; slack {res['slack_x_p_um']:.4f} µm "
              f"(twin {true_x:.4f}, error {res['slack_x_p_um'] - true_x:+.4f} µm), L0 {res['slack_length_um']:.4f} µm "
              f"(twin {true_l:.4f}, error {res['slack_length_um'] - true_l:+.4f} µm) ± {res['uncertainty_um']:.4f} µm")

        sid2 = c.post("/api/samples", json={"label": "seq-300", "diameter_nm": 300, "length_um": 50}).json()["id"]
        run(sid2, {"kind": "step", "preload_uN": 0.5, "step_uN": 1.9, "step_at_s": 0.3, "duration_s": 0.8})
        f0 = statistics.mean(forces(10))
        creep = run(sid2, {"kind": "creep", "preload_uN": 0.3, "preload_s": 0.5, "hold_uN": 1.0, "ramp_s": 0.2,
                           "hold_s": 0.5})
        a = creep["rig"]["approach"]
        print(f"creep from {f0:.3f} µN to its 0.3 µN preload: approach {a['ticks']} ticks at "
              f"{a['rate_n_per_s'] * 1e6:.3f} µN/s; {creep['status']}, outcome {creep['outcome']}")


if __name__ == "__main__":
    main()
