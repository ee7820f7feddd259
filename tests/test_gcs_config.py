"""GCS backend configuration checks that know the controller models, and the simulator's servo physics.

Per model (E-709, E-727, E-754) open() refuses a force channel that is a position sensor and an
"ADC Channel for Target" that names the force channel or anything but an analog input, quoting
where the layout is documented; describe() records the model, firmware and checked channels.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterator

import pytest
from gcs_simulator import MODELS as SIM_MODELS
from gcs_simulator import GcsSimulator, ServoDynamics
from gcs_simulator import calibration as gcs_calibration

from hardware import RigError
from hardware.gcs import GcsRig, GcsSettings
from hardware.gcs.models import MODELS

CAL = gcs_calibration("gcs config rig")


def spring(x_um: float) -> float:
    return 0.05 + 0.1 * max(x_um - 10.0, 0.0)


def make(sim: GcsSimulator, **kw: object) -> GcsRig:
    opts: dict[str, object] = {"host": "127.0.0.1", "port": sim.port, "check_link_on_open": False}
    opts.update(kw)
    return GcsRig(GcsSettings(**opts), CAL)  # type: ignore[arg-type]


@pytest.fixture
def e727() -> Iterator[GcsSimulator]:
    with GcsSimulator(model="E-727", tmx_um=90.0, analog_input=spring, force_input_channel=4) as s:
        yield s


def test_default_force_channel_2_is_refused_on_an_e727_as_a_position_sensor(e727: GcsSimulator) -> None:
    with pytest.raises(RigError) as refused:
        make(e727).open()  # force_channel defaults to 2
    message = str(refused.value)
    assert "force channel 2 is a position-sensor input of the E-727, not an analog input" in message
    assert "analog input (4–7)" in message
    assert "E727T0005" in message and "p. 90" in message
    assert not e727.servo  # refused before the servo came on


def test_force_on_an_e727_analog_input_reads_and_is_described(e727: GcsSimulator) -> None:
    rig = make(e727, force_channel=4)
    rig.open()
    rig.command(30e-6)
    f, x = rig.read()
    assert x == pytest.approx(30e-6, abs=1e-12)
    assert f == pytest.approx((spring(30.0) - CAL.force_offset_v) * CAL.force_sensitivity_n_per_v, rel=1e-9)
    d = rig.describe()
    assert d["model"] == "E-727"
    assert d["identity"]["firmware"] == e727.idn.split(",")[-1].strip()
    assert d["identity"]["serial_number"] == e727.idn.split(",")[-2].strip()
    assert d["channels"]["force_channel"] == 4 and d["channels"]["input_channels"] == 7
    assert d["channels"]["analog_inputs"] == list(SIM_MODELS["E-727"].analog_inputs)
    assert d["channels"]["position_sensors"] == list(SIM_MODELS["E-727"].sensor_channels)
    assert d["analog_target"] == "0x06000500 = 0 (analog control input disabled)"
    rig.close()


def test_the_force_channels_scaling_is_read_at_open_and_recorded_and_an_unknown_one_is_noted(e727: GcsSimulator) -> None:
    """The offset and gain that scale TSP? on the force channel go into describe() (so into every run); a parameter
    the controller does not know is recorded as not readable, and the rig opens all the same."""
    e727.channel_params[0x02000200][4] = -0.012
    e727.channel_params[0x02000300][4] = 2.5
    rig = make(e727, force_channel=4, recorded_parameters=(0x02000200, 0x02000300, 0x0E000123))
    rig.open()
    try:
        rec = rig.describe()["force_channel_parameters"]
        assert float(rec["0x02000200"]) == pytest.approx(-0.012) and float(rec["0x02000300"]) == pytest.approx(2.5)
        assert rec["0x0E000123"].startswith("not readable")
        f, x = rig.read()  # the link is in step after the refused query
        assert x > 0
    finally:
        rig.close()


@pytest.mark.parametrize("target, refusal", [
    (4, r"input channel 4 \(the force sensor\) drives axis 1's target \(parameter 0x06000500 'ADC Channel for Target' = 4\)"),
    (2, r"'ADC Channel for Target' of axis 1 is 2, which is not an analog input of the controller \(analog inputs: 4–7\)"),
])
def test_adc_channel_for_target_must_be_0(e727: GcsSimulator, target: int, refusal: str) -> None:
    e727.analog_target_channel = target
    with pytest.raises(RigError, match=refusal) as refused:
        make(e727, force_channel=4).open()
    assert "p. 93" in str(refused.value)  # the E-727 manual's parameter table
    assert not e727.servo


def test_adc_channel_for_target_on_another_analog_input_is_refused_for_the_gcs_backend(e727: GcsSimulator) -> None:
    """An analog control input would take over the target: the console's position commands would not move the piezo."""
    e727.analog_target_channel = 5
    with pytest.raises(RigError, match=r"analog input 5 drives the axis's target, so the controller would not follow "
                                       r"the console's position commands; set it to 0") as refused:
        make(e727, force_channel=4).open()
    assert "p. 93" in str(refused.value)
    assert not e727.servo


@pytest.mark.parametrize("model", ["E-709", "E-754"])
def test_position_sensor_as_force_channel_is_refused_on_single_axis_models(model: str) -> None:
    with GcsSimulator(model=model, analog_input=spring) as s:
        with pytest.raises(RigError, match=f"force channel 1 is a position-sensor input of the {model}") as refused:
            make(s, force_channel=1).open()
        if model == "E-754":  # no page known for its layout: the message says where to look
            assert "see the controller's user manual" in str(refused.value)
        rig = make(s, force_channel=2)
        rig.open()
        assert rig.describe()["model"] == model
        rig.close()


def test_configured_model_must_match_the_controller() -> None:
    with GcsSimulator(model="E-709") as s:
        with pytest.raises(RigError, match="the settings name an E-727 .* but the controller is an E-709"):
            make(s, controller_model="E-727").open()


def test_a_model_outside_the_table_is_opened_with_its_layout_not_checked() -> None:
    idn = "(c)2023 Physik Instrumente (PI) GmbH & Co. KG, E-712, 0117000001, 01.050"
    with GcsSimulator(idn=idn, analog_input=spring) as s:
        rig = make(s)
        rig.open()
        d = rig.describe()
        assert d["model"] is None and d["identity"]["model"] == "E-712"
        assert d["channels"]["layout"].startswith("not checked")
        rig.close()


def test_analog_inputs_from_the_settings_override_the_table(e727: GcsSimulator) -> None:
    """A model variant whose analog inputs differ from the table: the settings say which they are."""
    with pytest.raises(RigError, match=r"force channel 4 is not an analog input of the E-727 \(analog inputs: 5, 6"):
        make(e727, force_channel=4, analog_input_channels=(5, 6)).open()


def test_backend_table_agrees_with_the_simulated_layouts() -> None:
    for name, sim_model in SIM_MODELS.items():
        table = MODELS[name]
        assert table.position_sensors == sim_model.sensor_channels
        assert table.analog(max(sim_model.analog_inputs)) == sim_model.analog_inputs


# -- the simulator's physics ---------------------------------------------------------------------


class Clock:
    """A clock the test steps by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_position_follows_the_target_as_a_second_order_response() -> None:
    clock = Clock()
    dyn = ServoDynamics(f_n_hz=300.0, zeta=0.5)
    with GcsSimulator(tmx_um=90.0, analog_input=spring, servo=dyn, clock=clock) as s:
        rig = make(s)
        rig.open()
        rig.command(30e-6)  # a 20 µm step from 10 µm
        assert rig.read()[1] == pytest.approx(10e-6, abs=1e-12)  # no time has passed: not there yet
        dt = 2e-5
        xs = []
        for _ in range(2000):  # 40 ms
            clock.t += dt
            xs.append(rig.read()[1] * 1e6)
        rig.close()
    w = 2 * math.pi * dyn.f_n_hz
    wd = w * math.sqrt(1 - dyn.zeta**2)
    overshoot = math.exp(-math.pi * dyn.zeta / math.sqrt(1 - dyn.zeta**2))
    peak = max(xs)
    assert peak == pytest.approx(10.0 + 20.0 * (1 + overshoot), abs=0.01)
    assert (xs.index(peak) + 1) * dt == pytest.approx(math.pi / wd, abs=2 * dt)  # peak time of the step response
    assert 10.0 < xs[0] < 30.0
    assert xs[-1] == pytest.approx(30.0, abs=1e-6)


def test_sensor_noise_has_the_set_spread_and_no_bias() -> None:
    with GcsSimulator(analog_input=spring, position_noise_um=0.02, analog_noise_v=0.001, seed=7) as s:
        rig = make(s)
        rig.open()
        readings = [rig.read() for _ in range(400)]
        rig.close()
    xs = [x * 1e6 for _, x in readings]
    fs = [f for f, _ in readings]
    assert statistics.stdev(xs) == pytest.approx(0.02, rel=0.2)
    assert statistics.fmean(xs) == pytest.approx(10.0, abs=0.005)
    assert statistics.stdev(fs) == pytest.approx(0.001 * CAL.force_sensitivity_n_per_v, rel=0.2)
