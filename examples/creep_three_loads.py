"""Worked example: creep of one fibril at three hold forces, then its creep compliance J(t).

What this script does, step by step:

1. connect to a running console (`fibril serve`), on the simulated twin or a real rig;
2. find the fibril sample by its label, or register it with its diameter and length;
3. queue three creep tests at three hold forces, with a rest between them, as ONE queue,
   so the console runs them one after the other without anyone at the keyboard;
4. wait for the queue, printing each run as it ends;
5. read every run's ticks back from the console's database (through the API);
6. compute the creep compliance J(t) = strain(t) / stress for each run, with
   stress = mean measured hold force / (π d² / 4), and plot the three J(t) curves on a
   logarithmic time axis into a PNG (plus a CSV of the curves for a spreadsheet).

Run it with the console started in another terminal:

    .venv/bin/fibril serve                                  # terminal 1
    .venv/bin/python examples/creep_three_loads.py          # terminal 2

`--short` (or FIBRIL_EXAMPLE_SHORT=1) shrinks every time so the test suite can run it in a few
seconds; a real experiment uses the times set below. Adapt the PARAMETERS block to your fibril.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from pathlib import Path

import numpy as np

# Make `app` importable when the script is run from a clone without `pip install -e .`.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.client import Console, RunData  # noqa: E402  (the console's own client)
from app.protocols import CreepProtocol  # noqa: E402  (the same protocol model the API validates)

# ---------------------------------------------------------------------------------------------
# PARAMETERS: change these for your experiment (display units: µN, s, nm, µm)
# ---------------------------------------------------------------------------------------------
SERVER_URL = os.environ.get("FIBRIL_URL", "http://127.0.0.1:8000")   # where `fibril serve` listens
TOKEN = os.environ.get("FIBRIL_API_TOKEN")                           # only if the console has one set

SAMPLE_LABEL = "tendon-fibril-07"    # the fibril's label in the sample database
DIAMETER_NM = 180.0                  # measured diameter (AFM or SEM) [nm]: stress depends on d², so measure it well
LENGTH_UM = 50.0                     # initial length under the microscope [µm]: strain = elongation / length
SPECIES, TISSUE = "mouse", "tail tendon"

HOLD_FORCES_UN = [0.5, 1.0, 1.5]     # the three creep hold forces [µN]
PRELOAD_UN = 0.1                     # small force that keeps the fibril straight before loading [µN]
PRELOAD_S = 2.0                      # time at the preload before the step [s]
RAMP_S = 0.05                        # loading ramp from preload to hold [s]: fast, but not a jump
HOLD_S = 60.0                        # creep hold time [s]
RECOVERY_S = 30.0                    # time back at the preload after the hold, to watch recovery [s]
REST_S = 30.0                        # rest at zero force between the runs [s]

OUT_PNG = Path("creep_three_loads.png")   # where the plot goes
OUT_CSV = Path("creep_three_loads.csv")   # J(t) of the three runs as columns (for a spreadsheet)

# The shortened version for the test suite: same steps, seconds instead of minutes.
SHORT = dict(PRELOAD_S=0.2, HOLD_S=1.0, RECOVERY_S=0.0, REST_S=0.5)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--short", action="store_true", default=os.environ.get("FIBRIL_EXAMPLE_SHORT") == "1",
                   help="shrink every time (for tests); also FIBRIL_EXAMPLE_SHORT=1")
    p.add_argument("--server", default=SERVER_URL, help=f"console address (default {SERVER_URL})")
    p.add_argument("--sample", default=SAMPLE_LABEL, help=f"sample label (default {SAMPLE_LABEL})")
    p.add_argument("--hold-s", type=float, help=f"hold time [s] (default {HOLD_S:g})")
    p.add_argument("--recovery-s", type=float, help=f"recovery time [s] (default {RECOVERY_S:g})")
    p.add_argument("--rest-s", type=float, help=f"rest between runs [s] (default {REST_S:g})")
    p.add_argument("--out", type=Path, default=OUT_PNG, help=f"PNG file (default {OUT_PNG}); the CSV goes beside it")
    return p.parse_args(argv)


def compliance(data: RunData, protocol: CreepProtocol, diameter_m: float) -> tuple[np.ndarray, np.ndarray, float]:
    """J(t) over the hold [1/Pa], time from the middle of the loading ramp [s], and the stress σ0 [Pa]."""
    # The hold starts after the preload and the ramp; creep time counts from the middle of the ramp
    # (Zapas–Phillips, docs/analysis.md; times shorter than ~10 ramp times are still ramp-affected).
    hold_start = protocol.preload_s + protocol.ramp_s
    hold = (data.t_s >= hold_start) & (data.t_s < hold_start + protocol.hold_s)
    # Stress from the force the rig really held, not the setpoint: σ0 = mean(F) / A, A = π d²/4.
    area_m2 = math.pi * diameter_m**2 / 4
    stress_pa = float(np.mean(data.f_uN[hold])) * 1e-6 / area_m2
    # Strain is already dimensionless in the export (0.01 = 1 %), measured from the start of the run.
    # A fibril lengthened for good by an earlier run starts the next one slack, and its strain then
    # includes the slack the preload takes up: compare curves knowing their history (or re-measure L0).
    t = data.t_s[hold] - (protocol.preload_s + protocol.ramp_s / 2)
    return t, data.strain[hold] / stress_pa, stress_pa


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    times = dict(PRELOAD_S=PRELOAD_S, HOLD_S=HOLD_S, RECOVERY_S=RECOVERY_S, REST_S=REST_S)
    if args.short:
        times.update(SHORT)
    for name in ("hold_s", "recovery_s", "rest_s"):
        if getattr(args, name) is not None:
            times[name.upper()] = getattr(args, name)

    # Step 1: connect. Nothing happens on the rig yet; a wrong address fails here with a clear message.
    con = Console(args.server, token=TOKEN)
    print(f"console at {con.url}: rig {con.rig()['rig']['backend']}")

    # Step 2: find the sample by its label, or register it. An existing sample is used as it is
    # (its diameter and length come from the database, so old and new runs use the same numbers).
    sample = con.get_or_create_sample(args.sample, diameter_nm=DIAMETER_NM, length_um=LENGTH_UM,
                                      species=SPECIES, tissue=TISSUE)
    diameter_m = sample["diameter_nm"] * 1e-9
    print(f"sample {sample['label']!r} (id {sample['id']}): d = {sample['diameter_nm']:g} nm, "
          f"L0 = {sample['length_um']:g} µm")

    # Step 3: one creep protocol per hold force. CreepProtocol checks every field as you build it
    # (a negative hold force or a typo in a name fails right here, before anything is sent).
    protocols = [CreepProtocol(preload_uN=PRELOAD_UN, preload_s=times["PRELOAD_S"], hold_uN=f, ramp_s=RAMP_S,
                               hold_s=times["HOLD_S"], recovery_s=times["RECOVERY_S"]) for f in HOLD_FORCES_UN]
    # One queue: the console starts each run when the rig is free, unloads the fibril and rests
    # REST_S between them, and stops the queue if a run fails (a ruptured fibril ends the series).
    queue = con.start_queue(protocols, sample=sample, rest_s=times["REST_S"], stop_on_failure=True,
                            name=f"creep at {', '.join(f'{f:g}' for f in HOLD_FORCES_UN)} µN")
    total = sum(p.preload_s + p.ramp_s + p.hold_s + p.recovery_s for p in protocols) + times["REST_S"] * 2
    print(f"queue {queue['id']}: {len(protocols)} creep runs, about {total:.0f} s plus unloading")

    # Step 4: wait. `wait_queue` asks the console every quarter second; `show` prints each change.
    printed: set[tuple[int, str]] = set()

    def show(q: dict) -> None:
        for item in q["items"]:
            key = (item["position"], item["status"])
            if item["status"] != "pending" and key not in printed:
                printed.add(key)
                print(f"  run {item['position'] + 1}/{len(q['items'])} at {item['protocol']['hold_uN']:g} µN: "
                      f"{item['status']}")

    queue = con.wait_queue(queue["id"], timeout_s=total * 3 + 120, on_change=show)
    if queue["status"] != "completed":
        print(f"the queue ended {queue['status']}: {queue['reason']}", file=sys.stderr)
        return 1

    # Step 5: read each run back from the database: its record (protocol snapshot, key results)
    # and every tick as numpy arrays (t_s, f_uN, strain, ...). This works as well days later.
    runs = con.queue_runs(queue)
    curves = []
    for run in runs:
        protocol = CreepProtocol.model_validate(run["protocol"])
        data = con.data(run["id"])
        t, j, stress = compliance(data, protocol, diameter_m)
        curves.append((protocol.hold_uN, stress, t, j))
        print(f"run {run['id']}: hold {protocol.hold_uN:g} µN → σ0 = {stress / 1e6:.1f} MPa, "
              f"J at end of hold = {j[-1] * 1e9:.3f} 1/GPa ({len(data)} ticks)")

    # Step 6: plot J(t) for the three loads on a log time axis. If the fibril were linear
    # viscoelastic the three curves would lie on top of each other; a spread shows nonlinearity.
    import matplotlib

    matplotlib.use("Agg")  # draw to a file, no window needed
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for hold_uN, stress, t, j in curves:
        keep = t > 0  # log axis: only times after the ramp midpoint
        ax.plot(t[keep], j[keep] * 1e9, label=f"{hold_uN:g} µN (σ₀ = {stress / 1e6:.0f} MPa)")
    ax.set_xscale("log")
    ax.set_xlabel("time from the middle of the loading ramp t [s]")
    ax.set_ylabel("creep compliance J(t) [1/GPa]")
    ax.set_title(f"Creep of {sample['label']} (d = {sample['diameter_nm']:g} nm)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    plt.close(fig)

    # The curves as a CSV: one time column and one J column per run (same length within a run).
    out_csv = args.out.with_suffix(".csv")
    with open(out_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run_id", "hold_uN", "stress_MPa", "t_s", "J_per_GPa"])
        for run, (hold_uN, stress, t, j) in zip(runs, curves):
            for ti, ji in zip(t, j):
                w.writerow([run["id"], hold_uN, f"{stress / 1e6:.9g}", f"{ti:.6f}", f"{ji * 1e9:.9g}"])
    print(f"plot: {args.out}\ncurves: {out_csv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
