"""The `Rig` contract, checked the same way on every backend.

The twin; the GCS backend on a real socket to the GCS controller simulator; the DAQ backend on
its fake NI-DAQmx seam (the driver itself is exercised only behind the `hardware` marker).
"""

from __future__ import annotations

import datetime
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from daq_fake import FakeDaqIO
from gcs_simulator import GcsSimulator

from hardware import Rig
from hardware.calibration import Calibration
from hardware.daq import DaqRig, DaqSettings
from hardware.gcs import GcsRig, GcsSettings
from hardware.sim import SimulatedRig, TwinParams

CAL = Calibration(
    rig_name="contract rig",
    calibrated_on=datetime.date(2026, 3, 1),
    kc_n_per_m=5.0,
    kc_uncertainty_n_per_m=0.2,
    kc_method="thermal tune",
    force_sensitivity_n_per_v=2e-6,
    force_offset_v=0.05,
    travel_min_m=0.0,
    travel_max_m=80e-6,
)


CAL_DAQ = CAL.model_copy(
    update={
        "piezo_command_scale_m_per_v": 10e-6,
        "piezo_command_offset_v": 0.2,
        "piezo_monitor_scale_m_per_v": 10e-6,
        "piezo_monitor_offset_v": 0.1,
    }
)


@dataclass
class Case:
    rig: Rig
    sim: GcsSimulator | None
    tolerance_m: float
    daq_io: FakeDaqIO | None = None


@pytest.fixture(params=["sim", "gcs", "daq"])
def case(request: pytest.FixtureRequest) -> Iterator[Case]:
    if request.param == "sim":
        yield Case(SimulatedRig(TwinParams(seed=3)), None, 20e-9)
        return
    if request.param == "daq":
        io = FakeDaqIO(force_volts=lambda x: 0.05 + 1e5 * max(x - 10e-6, 0.0))
        rig = DaqRig(DaqSettings(), CAL_DAQ, io)
        yield Case(rig, None, 1e-12, io)
        rig.close()
        return
    # A spring on the analog input: 0.1 V per µm beyond 10 µm.
    with GcsSimulator(tmn_um=0.0, tmx_um=90.0, analog_input=lambda x_um: 0.05 + 0.1 * max(x_um - 10.0, 0.0)) as sim:
        # Link timing is tested in test_gcs.py; the simulator shares this process's GIL.
        settings = GcsSettings(host="127.0.0.1", port=sim.port, check_link_on_open=False)
        rig = GcsRig(settings, CAL)
        yield Case(rig, sim, 1e-12)
        rig.close()


def drive(rig: Rig, x_m: float, ticks: int) -> tuple[float, float]:
    """Command x_m for `ticks` ticks; the last reading."""
    for _ in range(ticks):
        rig.read()
        rig.command(x_m)
    return rig.read()


def test_is_a_rig_and_does_no_io_before_open(case: Case) -> None:
    assert isinstance(case.rig, Rig)
    assert case.rig.period_s > 0
    assert isinstance(case.rig.virtual_time, bool)
    if case.sim is not None:
        assert case.sim.received == []
    if case.daq_io is not None:
        assert case.daq_io.opens == 0


def test_open_read_gives_finite_si_values_inside_the_travel(case: Case) -> None:
    rig = case.rig
    rig.open()
    f, x = rig.read()
    assert math.isfinite(f) and math.isfinite(x)
    assert rig.limits.x_min_m - case.tolerance_m <= x <= rig.limits.x_max_m + case.tolerance_m
    assert abs(f) < 1e-3  # newtons, not micronewtons
    rig.close()


def test_commanded_position_is_reached(case: Case) -> None:
    rig = case.rig
    rig.open()
    _, x = drive(rig, 30e-6, 300)
    assert x == pytest.approx(30e-6, abs=case.tolerance_m + 1e-12)
    rig.close()


def test_commands_are_clamped_to_the_limits(case: Case) -> None:
    rig = case.rig
    rig.open()
    _, x_hi = drive(rig, rig.limits.x_max_m + 50e-6, 300)
    assert x_hi == pytest.approx(rig.limits.x_max_m, abs=case.tolerance_m + 1e-12)
    _, x_lo = drive(rig, rig.limits.x_min_m - 50e-6, 300)
    assert x_lo == pytest.approx(rig.limits.x_min_m, abs=case.tolerance_m + 1e-12)
    if case.sim is not None:
        assert max(case.sim.moves_um) <= case.sim.tmx_um
        assert case.sim.error == 0  # no MOV out of range was ever sent
    rig.close()


def test_nan_command_never_reaches_the_actuator(case: Case) -> None:
    rig = case.rig
    rig.open()
    _, x0 = drive(rig, 25e-6, 300)
    _, x1 = drive(rig, float("nan"), 50)
    assert math.isfinite(x1)
    assert x1 == pytest.approx(x0, abs=case.tolerance_m + 1e-12)
    if case.sim is not None:
        assert not any("nan" in line.lower() for line in case.sim.received)
    rig.close()


def test_stop_holds_and_is_idempotent_then_close_twice(case: Case) -> None:
    rig = case.rig
    rig.open()
    _, x0 = drive(rig, 20e-6, 300)
    rig.stop()
    rig.stop()
    _, x1 = drive(rig, 60e-6, 300)  # ignored while stopped
    assert x1 == pytest.approx(x0, abs=case.tolerance_m + 1e-12)
    rig.close()
    rig.close()


def test_rearm_accepts_commands_again(case: Case) -> None:
    rig = case.rig
    rig.open()
    drive(rig, 20e-6, 300)
    rig.stop()
    rig.rearm()  # type: ignore[attr-defined]
    _, x = drive(rig, 40e-6, 300)
    assert x == pytest.approx(40e-6, abs=case.tolerance_m + 1e-12)
    rig.close()


def test_describe_names_backend_and_model_or_calibration(case: Case) -> None:
    rig = case.rig
    rig.open()
    d = rig.describe()
    json.dumps(d)  # storable as a run snapshot
    assert d["backend"] == rig.backend
    if rig.backend == "sim":
        assert d["twin"]["seed"] == 3
    else:
        cal = CAL_DAQ if rig.backend == "daq" else CAL
        assert d["calibration"] == cal.model_dump(mode="json")
        assert d["limits"]["x_max_m"] == pytest.approx(80e-6)
    rig.close()
