"""Settings of a rig on a PI digital piezo controller (GCS 2 command set, e.g. E-709, E-727, E-754)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class GcsSettings(BaseModel):
    """How to reach the controller, which axis and input channel to use, and the timing rules."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    interface: Literal["tcp", "serial", "usb"] = Field(
        "tcp", description="tcp: TCP/IP; serial: RS-232 or a USB virtual COM port; usb: native USB"
    )
    host: str = Field("", description="controller address for interface tcp")
    port: int = Field(50000, ge=1, le=65535, description="controller TCP port (PI default 50000)")
    serial_port: str = Field("", description="serial device for interface serial, e.g. /dev/ttyUSB0 or COM3")
    baudrate: int = Field(115200, gt=0, description="serial baud rate")
    usb_serial_number: str = Field("", description="controller serial number for interface usb")
    usb_product_id: int | None = Field(None, ge=0, le=0xFFFF, description="USB product id for native USB")
    use_gcs_library: bool = Field(
        False, description="connect through PI's GCS 2 shared library instead of pipython's own interfaces"
    )
    axis: str = Field("1", min_length=1, max_length=8, description="GCS axis of the piezo")
    position_unit_m: float = Field(1e-6, gt=0, description="size of one controller position unit [m] (PI piezo axes: µm)")
    force_channel: int = Field(2, ge=1, le=64, description="input signal channel wired to the force sensor")
    force_query: Literal["TSP?", "TNS?"] = Field(
        "TSP?", description="TSP?: scaled input value; TNS?: normalised value (−100..100 over the input range)"
    )
    force_units_per_volt: float = Field(
        1.0, description="answer units per volt of force-sensor output (1 for TSP? scaled to volts; 10 for TNS? on ±10 V)"
    )
    period_s: float = Field(1e-3, ge=1e-4, le=0.1, description="control loop period [s]")
    combined_query: bool = Field(
        True, description="ask POS? and the force query in one write and read both answers (one round trip a tick); "
        "false: one query after the other through pipython"
    )
    timeout_s: float = Field(0.5, gt=0, le=30, description="longest wait for an answer [s]")
    error_check_every: int = Field(100, ge=1, le=10_000, description="ticks between ERR? queries")
    link_budget: float = Field(0.5, gt=0, le=1, description="share of the period one tick's link traffic may take (p99)")
    check_link_on_open: bool = Field(True, description="measure the link in open() and refuse a link too slow")
    check_ticks: int = Field(200, ge=10, le=100_000, description="ticks measured by check_link()")
    servo_off_on_stop: bool = Field(
        False, description="after holding, switch the servo off in stop() (default: stay in closed loop)"
    )
    force_max_n: float = Field(20e-6, gt=0, description="largest force the sensor measures [N]")
    analog_target_param: int | None = Field(
        0x06000500,
        description="parameter naming the input channel that drives the axis target (E-709/E-727 'ADC Channel for "
        "Target'); open() refuses when it is the force channel or not an analog input; None skips the check",
    )
    recorded_parameters: tuple[int, ...] = Field(
        (0x02000200, 0x02000300), description="parameters of the force input channel read at open and stored with "
        "every run (default: the offset and gain that scale its TSP? value); one the controller does not know is "
        "recorded as not readable"
    )
    controller_model: Literal["auto", "E-709", "E-727", "E-754"] = Field(
        "auto", description="controller model whose channel layout open() checks; auto: the model *IDN? names"
    )
    analog_input_channels: tuple[int, ...] | None = Field(
        None, description="input signal channels that are analog inputs, where this controller's variant differs "
        "from the model's table; None: the table's"
    )
    check_overflow: bool = Field(True, description="ask OVF? at open, re-arm and with every ERR?; an axis in overflow is a fault")
    recover_quiet_s: float = Field(
        0.05, gt=0, le=5, description="recover(): the link counts as flushed after this long without a byte [s]"
    )

    @model_validator(mode="after")
    def _check(self) -> GcsSettings:
        if self.force_units_per_volt == 0:
            raise ValueError("force_units_per_volt must be non-zero")
        if self.interface == "tcp" and not self.host:
            raise ValueError("interface tcp needs host")
        if self.interface == "serial" and not self.serial_port:
            raise ValueError("interface serial needs serial_port")
        if self.interface == "usb" and not self.usb_serial_number:
            raise ValueError("interface usb needs usb_serial_number")
        if self.analog_input_channels is not None and not all(1 <= c <= 64 for c in self.analog_input_channels):
            raise ValueError("analog_input_channels must be input signal channels 1..64")
        if self.interface == "usb" and not self.use_gcs_library and self.usb_product_id is None:
            raise ValueError("native USB without PI's library needs usb_product_id")
        return self

    def address(self) -> str:
        """Where the controller is, for messages and run snapshots."""
        if self.interface == "tcp":
            return f"tcp {self.host}:{self.port}"
        if self.interface == "serial":
            return f"serial {self.serial_port} @ {self.baudrate} Bd"
        return f"usb {self.usb_serial_number}"
