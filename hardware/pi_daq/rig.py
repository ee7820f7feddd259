"""A PI digital piezo controller in its own servo, its target driven by a DAQ's analog output.

The path labs wire for servo-rate force control: the controller closes the piezo's position loop
itself (tens of kHz), and takes its target from an analog control input ('ADC Channel for
Target' set to that input); the DAQ's AO drives the input, and the DAQ's AIs read the
controller's position monitor output and the force sensor, all on the DAQ's sample clock, which
paces the console's loop (`DaqRig`). GCS stays off the real-time path: at open it identifies
the controller, checks and records its configuration, and switches the servo on; then a
supervisor thread asks `ERR?`, `OVF?` and `POS?` a few times a second and compares the position
with the DAQ's command (the tracking error). What it finds becomes the reason of the next tick's
`RigError`, so the loop faults the usual way.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from ..calibration import Calibration
from ..daq import DaqRig, DaqSettings
from ..daq.io import DaqIO
from ..gcs import GcsSettings
from ..gcs._connect import connect, disconnect
from ..gcs.models import ANALOG_TARGET_PARAM, MODELS, SEE_MANUAL, ControllerModel, identify
from ..rig import RigError


class PiDaqSettings(BaseModel):
    """The DAQ's channels and clock, the controller's link and axis, and which controller input the DAQ's AO drives."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    daq: DaqSettings = Field(default_factory=DaqSettings, description="the DAQ card: AO to the controller's analog "
                             "control input, AIs from its position monitor output and the force sensor")
    gcs: GcsSettings = Field(..., description="how to reach the controller (interface, address, axis, model); its "
                             "force and tick settings are not used: force comes from the DAQ")
    target_input_channel: int = Field(..., ge=1, le=64, description="the controller's input signal channel the DAQ's "
                                      "AO is wired to; the axis' 'ADC Channel for Target' must name it")
    supervise_every_s: float = Field(0.1, ge=0.01, le=10, description="seconds between the supervisor's ERR?/OVF?/POS? rounds")
    tracking_error_max_m: float = Field(2e-6, gt=0, description="largest |POS? − commanded position| the supervisor "
                                        "accepts [m]")
    tracking_error_rounds: int = Field(3, ge=1, le=100, description="rounds in a row beyond tracking_error_max_m that "
                                       "make a fault (a step's transient passes in one)")


class PiDaqRig(DaqRig):
    """`DaqRig` whose AO drives a PI controller's analog control input, with the controller supervised over GCS."""

    backend = "pi_daq"

    def __init__(self, settings: PiDaqSettings, calibration: Calibration, io: DaqIO | None = None) -> None:
        super().__init__(settings.daq, calibration, io)
        self.servo_settings = settings
        self.controller: dict[str, Any] = {}
        """What open() read and checked on the controller (identity, channels, target source, travel)."""
        self.supervisor_fault: str | None = None
        """Why the supervisor stopped trusting the controller; the next read raises it."""
        self.supervision: dict[str, Any] = {"rounds": 0, "tracking_error_max_m": 0.0, "last_round_s": None}
        self._dev: Any = None
        self._g: Any = None
        self._model: ControllerModel | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._over = 0

    # -- GCS, off the real-time path --------------------------------------------------------
    def _open_controller(self) -> None:
        s = self.servo_settings.gcs
        try:
            self._dev = connect(s)
        except Exception as exc:  # noqa: BLE001 - every library failure is a RigError with its reason
            self._dev = None
            raise RigError(f"cannot reach the PI controller at {s.address()}: {type(exc).__name__}: {exc}") from exc
        try:
            self._check_controller()
        except RigError:
            self._close_controller()
            raise
        except Exception as exc:  # noqa: BLE001
            self._close_controller()
            raise RigError(f"PI controller at {s.address()} refused the setup: {type(exc).__name__}: {exc}") from exc

    def _check_controller(self) -> None:
        s, ps = self.servo_settings.gcs, self.servo_settings
        self._dev.timeout = int(s.timeout_s * 1000)
        self._dev.errcheck = True
        g = self._g = self._dev.gcsdevice
        identity = identify(str(g.qIDN()))
        family = identity.family
        if s.controller_model != "auto" and family is not None and family != s.controller_model:
            raise RigError(f"the settings name an {s.controller_model} (controller_model) but the controller is an "
                           f"{family}: {identity.idn!r}")
        model = self._model = MODELS.get(s.controller_model if s.controller_model != "auto" else (family or ""))
        g.qERR()
        axes = g.qSAI()
        if s.axis not in axes:
            raise RigError(f"controller {identity.idn!r} has no axis {s.axis!r} (it has {', '.join(axes)})")
        channels = int(g.qTSC())
        ch = ps.target_input_channel
        analog = (tuple(c for c in s.analog_input_channels if c <= channels) if s.analog_input_channels is not None
                  else model.analog(channels) if model is not None else None)
        name = model.name if model is not None else identity.idn
        layout = model.layout_source if model is not None else SEE_MANUAL
        if analog is not None and ch not in analog:
            raise RigError(f"target_input_channel {ch} is not an analog input of the {name} (analog inputs: "
                           f"{', '.join(map(str, analog)) or 'none'}; {layout}): wire the DAQ's "
                           f"{self.settings.ao_command_channel} to an analog input and name it")
        param = f"0x{ANALOG_TARGET_PARAM:08X}"
        source = model.target_source if model is not None else SEE_MANUAL
        answer = str(g.read(f"SPA? {s.axis} {param}"))
        try:
            value = int(answer.split("=", 1)[1].strip(), 0)
        except (IndexError, ValueError):
            raise RigError(f"unexpected answer to SPA? {s.axis} {param}: {answer.strip()!r}") from None
        if value != ch:
            now = ("0, so the analog control input is disabled and the controller would ignore the DAQ's output"
                   if value == 0 else f"{value}, a different input than the one the DAQ drives")
            raise RigError(f"parameter {param} 'ADC Channel for Target' of axis {s.axis} is {now}; set it to {ch} "
                           f"(target_input_channel) before pulling ({source})")
        if s.check_overflow and g.qOVF(s.axis)[s.axis]:
            raise RigError(f"axis {s.axis} of the PI controller is in overflow (OVF? {s.axis} = 1): bring it back "
                           "into range before opening")
        g.SVO(s.axis, True)
        if not g.qSVO(s.axis)[s.axis]:
            raise RigError(f"servo of axis {s.axis} did not switch on")
        unit = s.position_unit_m
        travel = (float(g.qTMN(s.axis)[s.axis]) * unit, float(g.qTMX(s.axis)[s.axis]) * unit)
        self._dev.errcheck = False  # from here ERR? is asked on the supervisor's schedule
        self.controller = {
            "idn": identity.idn, **identity.as_dict(), "axis": s.axis, "input_channels": channels,
            "target_input_channel": ch, "analog_inputs": list(analog) if analog is not None else None,
            "analog_target": f"{param} = {value}", "servo": True, "travel_m": list(travel), "layout": layout,
            "address": s.address(),
        }

    def _close_controller(self) -> None:
        dev, self._dev, self._g = self._dev, None, None
        if dev is not None:
            disconnect(dev)

    def _supervise(self) -> None:
        ps = self.servo_settings
        s = ps.gcs
        axis = s.axis
        while not self._stop.wait(ps.supervise_every_s):
            g = self._g
            if g is None:
                return
            t0 = time.perf_counter()
            try:
                code = int(g.qERR())
                over = bool(g.qOVF(axis)[axis]) if s.check_overflow else False
                pos_m = float(g.qPOS(axis)[axis]) * s.position_unit_m
            except Exception as exc:  # noqa: BLE001
                self._supervisor_says(f"lost the PI controller at {s.address()}: {type(exc).__name__}: {exc}")
                return
            target = self.target_m
            error = abs(pos_m - target) if math.isfinite(target) else 0.0
            sv = self.supervision
            sv["rounds"] += 1
            sv["last_round_s"] = time.perf_counter() - t0
            sv["tracking_error_max_m"] = max(sv["tracking_error_max_m"], error)
            if code:
                self._supervisor_says(f"the PI controller reports error {code} (ERR?)")
                return
            if over:
                self._supervisor_says(f"axis {axis} of the PI controller is in overflow (OVF? {axis} = 1): the piezo "
                                      "no longer follows its target")
                return
            self._over = self._over + 1 if error > ps.tracking_error_max_m else 0
            if self._over >= ps.tracking_error_rounds:
                self._supervisor_says(
                    f"tracking error {error * 1e6:.3f} um (POS? {pos_m * 1e6:.3f} um against the DAQ's command "
                    f"{target * 1e6:.3f} um) beyond {ps.tracking_error_max_m * 1e6:.3f} um for {self._over} rounds: "
                    "is the AO wired to the controller's analog input, its scaling right?")
                return

    def _supervisor_says(self, reason: str) -> None:
        self.supervisor_fault = reason

    def _start_supervisor(self) -> None:
        self._stop.clear()
        self._over = 0
        self._thread = threading.Thread(target=self._supervise, name="fibril-pi-supervisor", daemon=True)
        self._thread.start()

    def _stop_supervisor(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2 * self.servo_settings.gcs.timeout_s + self.servo_settings.supervise_every_s)

    # -- Rig contract -----------------------------------------------------------------------
    @property
    def target_m(self) -> float:
        """The piezo position the DAQ's AO commands now [m]."""
        return self._target_m

    def open(self) -> None:
        """Check and record the controller, switch its servo on, open the DAQ, start supervising."""
        if self._open:
            return
        self._open_controller()
        try:
            super().open()
        except RigError:
            self._close_controller()
            raise
        self.supervisor_fault = None
        self._start_supervisor()

    def read(self) -> tuple[float, float]:
        reason = self.supervisor_fault
        if reason is not None:
            self.fault, self._held = reason, True
            raise RigError(reason)
        return super().read()

    def recover(self) -> None:
        """Reconnect and re-check the controller, restart the DAQ's tasks, supervise again; RigError if either refuses."""
        self._stop_supervisor()
        self._close_controller()
        self._open_controller()
        super().recover()
        self.supervisor_fault = None
        self._start_supervisor()

    def close(self) -> None:
        self._stop_supervisor()
        super().close()
        self._close_controller()

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d["backend"] = self.backend
        d["controller"] = dict(self.controller)
        d["supervision"] = {**self.supervision, "fault": self.supervisor_fault,
                            "every_s": self.servo_settings.supervise_every_s}
        d["servo_settings"] = self.servo_settings.model_dump(mode="json", exclude={"daq"})
        return d
