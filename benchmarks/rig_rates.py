"""What each rig path costs per tick, on the simulators (no hardware here): the figures the rig section quotes.

- `gcs`: one tick of the GCS-only backend (`MOV`, `POS?`, the force query) over TCP on 127.0.0.1 to the
  GCS simulator in a process of its own, so the figure is the host side's floor (no controller
  latency, no network): median, p99 and max. Beside it, the time the same bytes take on RS-232 at
  115200 Bd (10 bits a byte), computed from the messages.
- `daq`: the loop's own work per tick when the DAQ's clock paces it: the console's `LoopThread` holds
  a force on the simulated card (tests/fake_nidaqmx.py) in simulated time, so the wall time per tick
  is the loop's computing plus the fake driver's; the fake driver's share is timed alone and taken off.
  Its complement to the period is the headroom a 1 kHz loop has.
- `pi_daq`: one supervisor round (`ERR?`, `OVF?`, `POS?`) over TCP to the GCS simulator.

    .venv/bin/python benchmarks/rig_rates.py [--ticks 5000] [--repeats 5]

Prints medians over the repeats.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import fake_nidaqmx as fake  # noqa: E402
from gcs_simulator import calibration as gcs_calibration  # noqa: E402

from app.loop import Ring, StartRun  # noqa: E402
from app.loop.thread import LoopThread  # noqa: E402
from app.loop.tick import LoopPlan, StrainReference  # noqa: E402
from controller import ControllerSettings, Hold, Program, build_controller  # noqa: E402
from hardware import Calibration  # noqa: E402
from hardware.daq import DaqRig, DaqSettings, NidaqmxIO  # noqa: E402
from hardware.gcs import GcsRig, GcsSettings  # noqa: E402


class _Patch:
    """`install()` wants pytest's monkeypatch; a benchmark keeps its patches for the whole run."""

    def setitem(self, mapping: dict[str, object], name: str, value: object) -> None:
        mapping[name] = value


def _percentiles(samples: list[float]) -> tuple[float, float, float]:
    a = np.sort(np.array(samples))
    return float(np.median(a)), float(a[min(len(a) - 1, int(np.ceil(0.99 * len(a))) - 1)]), float(a[-1])


def gcs_tick(ticks: int) -> tuple[float, float, float]:
    proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "gcs_simulator.py"), "--seconds", "120"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        rig = GcsRig(GcsSettings(host="127.0.0.1", port=port, check_link_on_open=False), gcs_calibration("bench"))
        rig.open()
        try:
            _, x = rig.read()
            times = []
            for _ in range(ticks):
                t0 = time.perf_counter()
                rig.read()
                rig.command(x)
                times.append(time.perf_counter() - t0)
        finally:
            rig.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    return _percentiles(times)


def serial_tick_s(baud: int = 115200) -> float:
    """RS-232 time of one GCS tick's bytes: MOV, POS? and its answer, TSP? and its answer."""
    lines = ["MOV 1 20.0000000\n", "POS? 1\n", "1=20.0000000\n", "TSP? 2\n", "2=0.0500000\n"]
    return sum(len(s) for s in lines) * 10 / baud


def daq_loop_work(ticks: int) -> tuple[float, float]:
    """(loop + fake driver, fake driver alone) wall time per tick [s], on simulated time."""
    cal = Calibration(rig_name="bench", calibrated_on="2026-12-01", kc_n_per_m=5.0, kc_method="given",
                      force_sensitivity_n_per_v=1e-6, piezo_command_scale_m_per_v=10e-6,
                      piezo_monitor_scale_m_per_v=10e-6, travel_max_m=90e-6)
    def rig_on(clock: fake.SimClock) -> tuple[DaqRig, fake.FakeCard]:
        card = fake.FakeCard(clock, position_m=20e-6, force_volts=lambda x: max(x - 20e-6, 0.0) * 0.45e6)
        fake.install(_Patch(), card)  # type: ignore[arg-type]
        rig = DaqRig(DaqSettings(timing="hw_single_point"), cal, NidaqmxIO(clock=clock.now_ns))
        rig.open()
        return rig, card

    clock = fake.SimClock()
    rig, _ = rig_on(clock)
    t0 = time.perf_counter()
    for _ in range(ticks):
        _, x = rig.read()
        rig.command(x)
    driver = (time.perf_counter() - t0) / ticks
    rig.close()

    clock = fake.SimClock()
    rig, card = rig_on(clock)
    loop = LoopThread(rig, Ring(ticks + 10_000), 1e-3, realtime_priority=False, clock=clock.now_ns,
                      sleep=clock.sleep, spin_ns=0)
    loop.start()
    loop.wait_ready()
    ctrl = build_controller(ControllerSettings(), 1e-3, 0.0, 90e-6)
    reads0 = card.reads
    t0 = time.perf_counter()
    loop.submit(StartRun(1, LoopPlan(ctrl, Program([Hold(1e-6, ticks * 1e-3)]), StrainReference(100e-6, 5.0))))
    while not any(e.kind == "ended" for e in tuple(loop.events)):
        time.sleep(0.005)
    wall = time.perf_counter() - t0
    n = card.reads - reads0
    loop.shutdown()
    rig.close()
    return wall / n, driver


def supervisor_round(rounds: int) -> tuple[float, float, float]:
    proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "gcs_simulator.py"), "--seconds", "60",
                             "--model", "E-727"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        from hardware.gcs._connect import connect, disconnect

        dev = connect(GcsSettings(host="127.0.0.1", port=port))
        g = dev.gcsdevice
        dev.errcheck = False
        times = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            g.qERR()
            g.qOVF("1")
            g.qPOS("1")
            times.append(time.perf_counter() - t0)
        disconnect(dev)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    return _percentiles(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ticks", type=int, default=5000)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    gcs = [gcs_tick(a.ticks) for _ in range(a.repeats)]
    daq = [daq_loop_work(a.ticks * 4) for _ in range(a.repeats)]
    sup = [supervisor_round(a.ticks // 10) for _ in range(a.repeats)]
    med = statistics.median
    print(f"gcs tick over TCP to the simulator: median {med(g[0] for g in gcs) * 1e6:.0f} us, "
          f"p99 {med(g[1] for g in gcs) * 1e6:.0f} us, max {med(g[2] for g in gcs) * 1e3:.2f} ms "
          f"(medians of {a.repeats} runs of {a.ticks} ticks)")
    print(f"gcs tick's bytes on RS-232 at 115200 Bd: {serial_tick_s() * 1e3:.2f} ms")
    work = med(d[0] for d in daq) - med(d[1] for d in daq)
    print(f"daq-paced loop: loop work per tick {work * 1e6:.0f} us (loop + fake driver {med(d[0] for d in daq) * 1e6:.0f} us, "
          f"fake driver {med(d[1] for d in daq) * 1e6:.0f} us): {work / 1e-3 * 100:.1f} % of a 1 ms period")
    print(f"pi_daq supervisor round (ERR?, OVF?, POS?): median {med(s[0] for s in sup) * 1e6:.0f} us, "
          f"p99 {med(s[1] for s in sup) * 1e6:.0f} us")


if __name__ == "__main__":
    main()
