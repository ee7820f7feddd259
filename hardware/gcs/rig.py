"""A rig on a PI digital piezo controller, spoken to in GCS 2 through PI's `pipython`.

Per tick the backend asks `POS? <axis>` and the force input (`TSP? <ch>` by default) in one
write and reads both answers, one round trip (`combined_query`; or one query after the other
through pipython), then sends `MOV <axis> <target>` (no answer). The controller keeps the only error it stores until
`ERR?` reads it, so `ERR?` (and `OVF?`, the axis' overflow state) is asked every
`error_check_every` ticks and at every state change, and a non-zero code becomes a `RigError`
naming it. pipython's own check (one `ERR?` after every command) would double the round trips,
so it is on only while opening.

GCS answers carry no request number: an answer that comes after its timeout would be read as
the answer to the next query. So every answer in a tick is checked to be `<item>=<number>` for
the item asked, and after any link fault (timeout, unreadable answer, closed connection) the
rig refuses to read until `recover()` (called by `rearm()` and `open()`) has brought the link
back in step: it reads and drops whatever the controller still sends until the link is quiet,
asks `*IDN?` and drops every line before the controller's own identity, reconnects (and checks
the setup again) when the link is gone, and reads once. Every exception from the library
(GCSError, OSError, ValueError from its answer parser, ...) becomes a `RigError` that says
what the rig was doing and why it failed.

Force: the cantilever sensor's voltage goes to an analog input of the controller (on an E-709
the analog input line of its I/O socket, input signal channel 2; on an E-727 channels 4–7),
read as `TSP?` with that channel's mechanics scaling set to read volts, or as `TNS?`
(−100..100 over the input range). `open()` refuses a force channel that is a position sensor
of the controller's model (`models.py`), and an "ADC Channel for Target" other than 0 (an
analog input driving the target would override the position commands sent here).
"""

from __future__ import annotations

import math
import re
import time
from typing import Any

from ..calibration import Calibration
from ..link_timing import LinkStats, LinkTimer, require_fast_link
from ..rig import RigError, RigLimits
from ._connect import connect, disconnect, interface
from .models import ANALOG_TARGET_PARAM, MODELS, ControllerModel, Identity, identify, looks_like_identity
from .settings import GcsSettings

_ITEM_VALUE = re.compile(r"^\s*(\S+?)\s*=\s*(\S+)\s*$")
_INTEGER = re.compile(r"^\s*-?\d+\s*$")


class _LinkGone(Exception):
    """The link to the controller is closed or the controller does not answer at all."""


def _translate(code: int) -> str:
    from pipython import GCSError

    return str(GCSError.translate_error(code))


def _why(exc: BaseException) -> str:
    """An exception as a reason: pipython's GCSError says its code and text; others get their type named."""
    name = type(exc).__name__
    return str(exc) if name == "GCSError" else f"{name}: {exc}"


def _unexpected(query: str, answer: str) -> RigError:
    return RigError(f"unexpected answer to {query!r}: {answer.strip()!r} (a stale or corrupted answer)")


class GcsRig:
    """Piezo on a PI GCS controller in closed loop; force from a controller analog input."""

    backend = "gcs"
    virtual_time = False

    def __init__(self, settings: GcsSettings, calibration: Calibration) -> None:
        self.settings = settings
        self.calibration = calibration
        self.period_s = settings.period_s
        self.limits = RigLimits(
            x_min_m=calibration.travel_min_m, x_max_m=calibration.travel_max_m, force_max_n=settings.force_max_n
        )
        self.link = LinkTimer()
        self.link_check: LinkStats | None = None
        self.fault: str | None = None
        self.idn = ""
        self.identity: Identity | None = None
        self.model: ControllerModel | None = None
        self.channels: dict[str, Any] = {}
        """the channel layout open() checked (for describe())."""
        self.controller_travel_m: tuple[float, float] | None = None
        self.analog_target = "not checked"
        self.force_channel_parameters: dict[str, str] = {}
        """What `SPA? <force channel> <param>` answered at open, per recorded parameter (stored with each run)."""
        self.recoveries = 0
        self.reconnects = 0
        self.last_recovery: dict[str, Any] | None = None
        self._dev: Any = None
        self._g: Any = None
        self._opened_idn: str | None = None
        self._link_fault: str | None = None
        """why the link is out of step (reads refused until recover()), or None."""
        self._held = False
        self._servo_released = False
        self._target_m = math.nan
        self._read_s = 0.0
        self._ticks = 0

    # -- Rig contract ---------------------------------------------------------------------
    def open(self) -> None:
        """Connect, check axis/channels/limits, servo on, hold the present position, measure the link.

        Already open: nothing, unless the link has failed; then `recover()` (resynchronise or reconnect).
        """
        if self._dev is not None and self._link_fault is None:
            return
        if self._dev is not None or self._opened_idn is not None:
            self.recover()
            self._held = False
            return
        self._connect_and_setup()
        if self.settings.check_link_on_open:
            try:
                self.check_link()
            except RigError:
                self.close()
                raise

    def _connect_and_setup(self) -> None:
        s = self.settings
        try:
            self._dev = connect(s)
        except Exception as exc:  # noqa: BLE001 - every library failure is a RigError with its reason
            self._dev = None
            raise RigError(f"cannot reach the GCS controller at {s.address()}: {_why(exc)}") from exc
        try:
            self._setup()
        except RigError:
            self._drop()
            raise
        except Exception as exc:  # noqa: BLE001
            self._drop()
            raise RigError(f"GCS controller at {s.address()} refused the setup: {_why(exc)}") from exc

    def _setup(self) -> None:
        s, dev = self.settings, self._dev
        dev.timeout = int(s.timeout_s * 1000)
        dev.errcheck = True
        g = dev.gcsdevice
        self._g = g
        idn = str(g.qIDN()).strip()
        if self._opened_idn is not None and idn != self._opened_idn:
            raise RigError(f"a different controller answers at {s.address()}: {idn!r} (the rig was opened on {self._opened_idn!r})")
        self.idn = idn
        self.identity = identify(idn)
        self.model = self._model(self.identity)
        g.qERR()  # the controller keeps one error: clear what an earlier session left
        axes = g.qSAI()
        if s.axis not in axes:
            raise RigError(f"controller {self.idn!r} has no axis {s.axis!r} (it has {', '.join(axes)})")
        channels = int(g.qTSC())
        if s.force_channel > channels:
            raise RigError(f"force channel {s.force_channel} does not exist: controller {self.idn!r} has {channels} input channels")
        self._check_force_channel(channels)
        self._check_analog_target()
        self._record_parameters()
        if s.check_overflow:
            self._check_overflow_on_open()
        unit = s.position_unit_m
        tmn = float(g.qTMN(s.axis)[s.axis]) * unit
        tmx = float(g.qTMX(s.axis)[s.axis]) * unit
        self.controller_travel_m = (tmn, tmx)
        cal = self.calibration
        lo, hi = max(tmn, cal.travel_min_m), min(tmx, cal.travel_max_m)
        if not lo < hi:
            raise RigError(
                f"calibrated travel {cal.travel_min_m * 1e6:.3f}..{cal.travel_max_m * 1e6:.3f} um lies outside the "
                f"controller's travel {tmn * 1e6:.3f}..{tmx * 1e6:.3f} um (TMN?/TMX?)"
            )
        self.limits = RigLimits(x_min_m=lo, x_max_m=hi, force_max_n=s.force_max_n)
        g.SVO(s.axis, True)
        if not g.qSVO(s.axis)[s.axis]:
            raise RigError(f"servo of axis {s.axis} did not switch on")
        x0 = float(g.qPOS(s.axis)[s.axis]) * unit
        self._target_m = min(max(x0, lo), hi)
        if self._target_m != x0:
            g.MOV(s.axis, self._target_m / unit)
        dev.errcheck = False  # from here ERR? is asked on our schedule (module docstring)
        self._opened_idn = idn
        self._link_fault = None
        self._held = False
        self._servo_released = False
        self.fault = None
        self._ticks = 0
        self.link.reset()

    # -- configuration checks -------------------------------------------------------------
    def _model(self, identity: Identity) -> ControllerModel | None:
        wanted = self.settings.controller_model
        found = identity.family
        if wanted == "auto":
            return MODELS[found] if found else None
        if found is not None and found != wanted:
            raise RigError(f"the settings name an {wanted} (controller_model) but the controller is an {found}: {identity.idn!r}")
        return MODELS[wanted]

    def _check_force_channel(self, channels: int) -> None:
        s, model = self.settings, self.model
        ch = s.force_channel
        sensors: tuple[int, ...] = model.position_sensors if model else ()
        if s.analog_input_channels is not None:
            analog: tuple[int, ...] | None = tuple(c for c in s.analog_input_channels if c <= channels)
            source = "analog_input_channels in the settings"
        elif model is not None:
            analog, source = model.analog(channels), model.layout_source
        else:
            analog, source = None, "not checked: the controller's model is not in the table (E-709, E-727, E-754)"
        name = model.name if model else self.idn
        self.channels = {
            "force_channel": ch, "input_channels": channels, "position_sensors": list(sensors),
            "analog_inputs": list(analog) if analog is not None else None, "layout": source,
        }
        if ch in sensors and s.analog_input_channels is None:
            raise RigError(
                f"force channel {ch} is a position-sensor input of the {name}, not an analog input "
                f"({source}); wire the force sensor to an analog input ({_channel_list(analog)}) and set force_channel to it"
            )
        if analog is not None and ch not in analog:
            raise RigError(
                f"force channel {ch} is not an analog input of the {name} (analog inputs: {_channel_list(analog)}; {source})"
            )

    def _check_analog_target(self) -> None:
        s, g = self.settings, self._g
        if s.analog_target_param is None:
            self.analog_target = "not checked"
            return
        param = f"0x{s.analog_target_param:08X}"
        term = "'ADC Channel for Target'" if s.analog_target_param == ANALOG_TARGET_PARAM else "the analog target parameter"
        source = self.model.target_source if self.model and s.analog_target_param == ANALOG_TARGET_PARAM else "see the controller's user manual"
        try:
            answer = g.read(f"SPA? {s.axis} {param}")
            value = int(answer.split("=", 1)[1].strip(), 0)
        except Exception as exc:  # noqa: BLE001 - not every model has the parameter: record it, go on
            self.analog_target = f"not readable ({_why(exc)})"
            self._drain_and_clear()
            return
        if value == s.force_channel:
            raise RigError(
                f"input channel {s.force_channel} (the force sensor) drives axis {s.axis}'s target "
                f"(parameter {param} {term} = {value}); set it to 0 before pulling ({source})"
            )
        analog = self.channels.get("analog_inputs")
        if value != 0 and analog is not None and value not in analog:
            raise RigError(
                f"parameter {param} {term} of axis {s.axis} is {value}, which is not an analog input of the controller "
                f"(analog inputs: {_channel_list(analog)}): 0 disables the analog control input, anything else must "
                f"name an analog input ({source})"
            )
        if value != 0:
            # An enabled analog control input takes over the axis's target: the position commands this backend
            # sends each tick would not move the piezo.
            raise RigError(
                f"parameter {param} {term} of axis {s.axis} is {value}: analog input {value} drives the axis's target, "
                f"so the controller would not follow the console's position commands; set it to 0 to drive the piezo "
                f"over GCS ({source})"
            )
        self.analog_target = f"{param} = 0 (analog control input disabled)"

    def _record_parameters(self) -> None:
        """Read the force channel's scaling parameters for the run snapshot; a parameter the model lacks is noted."""
        s, g = self.settings, self._g
        out: dict[str, str] = {}
        for param in s.recorded_parameters:
            key = f"0x{param:08X}"
            try:
                answer = str(g.read(f"SPA? {s.force_channel} {key}"))
                out[key] = answer.split("=", 1)[1].strip()
            except Exception as exc:  # noqa: BLE001 - not every model has every parameter: record it, go on
                out[key] = f"not readable ({_why(exc)})"
                self._drain_and_clear()
        self.force_channel_parameters = out

    def _check_overflow_on_open(self) -> None:
        s = self.settings
        try:
            over = self._g.qOVF(s.axis)[s.axis]
        except Exception as exc:  # noqa: BLE001
            raise RigError(
                f"controller {self.idn!r} does not answer OVF? {s.axis} ({_why(exc)}); set check_overflow false "
                "for a controller without it"
            ) from exc
        if over:
            raise RigError(self._overflow_message())

    def _overflow_message(self) -> str:
        axis = self.settings.axis
        return (
            f"axis {axis} of the GCS controller is in overflow (OVF? {axis} = 1): its control value is out of range, "
            "so the piezo no longer follows the target; bring the axis back into range (or switch its servo off and on) "
            "before re-arming"
        )

    # -- ticks ----------------------------------------------------------------------------
    def _answer(self, query: str) -> str:
        """The raw answer to one query through pipython's message layer (no ERR? after it)."""
        return str(self._g.read(query))

    def _value(self, cmd: str, item: str | int) -> float:
        """The number in the answer `<item>=<number>` to `<cmd> <item>`; RigError for any other answer."""
        query = f"{cmd} {item}"
        answer = self._answer(query)
        m = _ITEM_VALUE.match(answer)
        if m is None or m.group(1) != str(item):
            raise _unexpected(query, answer)
        try:
            return float(m.group(2))
        except ValueError:
            raise _unexpected(query, answer) from None

    def _error_code(self) -> int:
        answer = self._answer("ERR?")
        if not _INTEGER.match(answer):
            raise _unexpected("ERR?", answer)
        return int(answer)

    def _require_link(self) -> Any:
        g = self._g
        if g is None:
            raise RigError("GCS rig is not open")
        if self._link_fault is not None:
            raise RigError(f"the link to the GCS controller at {self.settings.address()} is out of step "
                           f"({self._link_fault}); re-arm it first")
        return g

    def _values(self, queries: tuple[tuple[str, str], ...]) -> list[float]:
        """Send every `<cmd> <item>` query in one write, read their answers in order: one round trip.

        GCS answers a multi-item query with lines ending " \n" and its last line with a bare "\n", so an
        answer is complete at a LF not preceded by a space. Each must be `<item>=<number>` for its item;
        bytes after the last answer (an answer that arrived late) are an unexpected answer too.
        """
        link = interface(self._dev)
        text = "".join(f"{cmd} {item}\n" for cmd, item in queries)
        link.send(text)
        timeout = self.settings.timeout_s
        deadline = time.monotonic() + timeout
        buf, answers = "", list[str]()
        while len(answers) < len(queries):
            chunk = str(link.read())
            if chunk:
                buf += chunk
                deadline = time.monotonic() + timeout  # as pipython: the timeout runs from the last byte
                start = 0
                while len(answers) < len(queries):
                    end = buf.find("\n", start)
                    while end > 0 and buf[end - 1] == " ":
                        end = buf.find("\n", end + 1)
                    if end < 0:
                        break
                    answers.append(buf[:end])
                    buf, start = buf[end + 1:], 0
            elif time.monotonic() > deadline:
                raise TimeoutError(f"no answer to {text.strip()!r} within {timeout:.3f} s (got {len(answers)} of "
                                   f"{len(queries)})")
        if buf:
            raise _unexpected(text.strip(), "\n".join(answers) + "\n" + buf)
        values = []
        for (cmd, item), answer in zip(queries, answers):
            m = _ITEM_VALUE.match(answer)
            if m is None or m.group(1) != str(item):
                raise _unexpected(f"{cmd} {item}", answer)
            try:
                values.append(float(m.group(2)))
            except ValueError:
                raise _unexpected(f"{cmd} {item}", answer) from None
        return values

    def read(self) -> tuple[float, float]:
        """(force [N], piezo position [m]) from `POS?` and the force input channel."""
        self._require_link()
        s = self.settings
        t0 = time.perf_counter()
        try:
            if s.combined_query:
                pos, raw = self._values((("POS?", s.axis), (s.force_query, str(s.force_channel))))
            else:
                pos = self._value("POS?", s.axis)
                raw = self._value(s.force_query, s.force_channel)
        except Exception as exc:  # noqa: BLE001
            raise self._lose_link("reading", exc) from exc
        self._read_s = time.perf_counter() - t0
        return self.calibration.force_n(raw / s.force_units_per_volt), pos * s.position_unit_m

    def command(self, x_p_m: float) -> None:
        """Move to x_p_m [m], clamped to the travel; NaN or a stopped rig keep the last target."""
        g = self._g
        if g is None:
            raise RigError("GCS rig is not open")
        if self._held:
            return
        if x_p_m == x_p_m:  # NaN never reaches the piezo
            lim = self.limits
            self._target_m = lim.x_min_m if x_p_m < lim.x_min_m else lim.x_max_m if x_p_m > lim.x_max_m else x_p_m
        s = self.settings
        t0 = time.perf_counter()
        code, over = 0, False
        try:
            g.MOV(s.axis, self._target_m / s.position_unit_m)
            self._ticks += 1
            if self._ticks % s.error_check_every == 0:
                code = self._error_code()
                over = s.check_overflow and bool(self._value("OVF?", s.axis))
        except Exception as exc:  # noqa: BLE001
            raise self._lose_link("moving", exc) from exc
        self.link.add(self._read_s + time.perf_counter() - t0)
        self._read_s = 0.0
        if code:
            raise self._raise_fault(f"GCS controller reports error {code}: {_translate(code)}")
        if over:
            raise self._raise_fault(self._overflow_message())

    def stop(self) -> None:
        """Send no new targets (the controller holds the last one in closed loop); then the servo as configured."""
        self._held = True
        g = self._g
        if g is None or self._servo_released or not self.settings.servo_off_on_stop:
            return
        axis = self.settings.axis
        try:
            g.SVO(axis, False)
            if self._link_fault is not None:  # an answer now could be a stale one: do not trust it
                self.fault = self.fault or f"servo off sent in stop() but not confirmed (link out of step: {self._link_fault})"
            elif self._value("SVO?", axis):  # SVO has no answer: ask, which also waits for the controller
                self.fault = self.fault or f"servo of axis {axis} did not switch off in stop()"
            else:
                self._servo_released = True
        except Exception as exc:  # noqa: BLE001 - stop() is the safety path: record, never raise
            self.fault = self.fault or f"servo off failed in stop(): {_why(exc)}"
            self._link_fault = self._link_fault or f"servo off failed: {_why(exc)}"

    def recover(self) -> None:
        """Bring the link back in step after a fault, or say why not (RigError).

        Reads and drops what the controller still sends until nothing arrives for `recover_quiet_s`,
        asks `*IDN?` and drops every line before the controller's own identity; a closed link or no
        answer at all means the link is gone: reconnect, check the setup again and require the same
        controller. Then one reading (`POS?` and the force input). The rig stays stopped: `rearm()`
        lets commands through again.
        """
        s = self.settings
        if self._dev is None and self._opened_idn is None:
            raise RigError("GCS rig is not open")
        gone: str | None = "the link was closed" if self._dev is None else None
        report: dict[str, Any] = {"reconnected": False}
        if self._dev is not None:
            try:
                report.update(self._resync())
            except _LinkGone as exc:
                gone = str(exc)
        if gone is not None:
            self._drop()
            try:
                self._connect_and_setup()
            except RigError as exc:
                self._link_fault = self._link_fault or gone
                raise RigError(f"cannot recover the GCS controller at {s.address()} ({gone}): {exc}") from exc
            self.reconnects += 1
            report.update(reconnected=True, reason=gone)
        self._held = True  # commands wait for rearm()
        self._link_fault = None
        try:
            self.read()
        except RigError as exc:
            raise RigError(f"the GCS controller at {s.address()} answered *IDN? but not the first reading: {exc}") from exc
        self.recoveries += 1
        self.last_recovery = report

    def _resync(self) -> dict[str, Any]:
        """Flush until quiet, then `*IDN?` until the controller's identity: the link is in step. _LinkGone if it is not there."""
        s = self.settings
        link = interface(self._dev)
        dropped = 0
        start = last = time.monotonic()
        while True:  # 1. what is still on its way: late answers, the rest of a split one
            chunk = self._raw_read(link)
            now = time.monotonic()
            if chunk:
                dropped += len(chunk)
                last = now
            elif now - last >= s.recover_quiet_s:
                break
            else:
                time.sleep(5e-4)
            if now - start > s.timeout_s + s.recover_quiet_s:
                raise RigError(f"the GCS controller at {s.address()} does not stop sending ({dropped} bytes in "
                               f"{now - start:.3f} s); it is not answering queries")
        try:
            link.send("*IDN?\n")
        except Exception as exc:  # noqa: BLE001
            raise _LinkGone(f"*IDN? could not be sent: {_why(exc)}") from exc
        buf, stale = "", 0
        deadline = time.monotonic() + s.timeout_s
        while True:  # 2. answers sent before *IDN? come first; its answer puts the link in step
            chunk = self._raw_read(link)
            if chunk:  # the controller is still sending: give it the timeout from its last byte, as pipython does
                deadline = time.monotonic() + s.timeout_s
            buf += chunk
            while "\n" in buf:
                line, buf = buf.split("\n", 1)
                if line.strip() == self.idn:
                    dropped += len(buf)
                    return {"dropped_bytes": dropped, "stale_lines": stale}
                if looks_like_identity(line):
                    raise RigError(f"a different controller answers at {s.address()}: {line.strip()!r} "
                                   f"(the rig was opened on {self.idn!r})")
                stale += 1
                dropped += len(line) + 1
            if time.monotonic() > deadline:
                raise _LinkGone(f"no answer to *IDN? within {s.timeout_s:.3f} s")
            if not chunk:
                time.sleep(5e-4)

    @staticmethod
    def _raw_read(link: Any) -> str:
        try:
            return str(link.read())
        except Exception as exc:  # noqa: BLE001
            raise _LinkGone(_why(exc)) from exc

    def _drain_and_clear(self) -> None:
        """After a failed query while opening: drop a late answer and the error it left."""
        try:
            self._resync()
            self._g.qERR()
        except Exception:  # noqa: BLE001 - the setup's next query reports a link that is really broken
            pass

    def rearm(self) -> None:
        """Accept commands again after `stop()` or a fault, once the link is in step and the controller reports no error."""
        if self._dev is None and self._opened_idn is None:
            raise RigError("GCS rig is not open")
        if self._dev is None or self._link_fault is not None:
            self.recover()
        s = self.settings
        try:
            code = self._error_code()
            if code:
                raise RigError(f"GCS controller still reports error {code}: {_translate(code)}")
            if s.check_overflow and self._value("OVF?", s.axis):
                raise RigError(self._overflow_message())
            if self._servo_released or not self._value("SVO?", s.axis):
                self._g.SVO(s.axis, True)  # PI controllers set the target to the present position here
                self._servo_released = False
            self._target_m = self._value("POS?", s.axis) * s.position_unit_m
        except RigError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self._lose_link("re-arming", exc) from exc
        self.fault = None
        self._held = False

    @property
    def held(self) -> bool:
        return self._held

    def close(self) -> None:
        """Stop, then disconnect; idempotent."""
        if self._dev is None:
            self._opened_idn = None
            return
        self.stop()
        self._drop()
        self._opened_idn = None

    def _drop(self) -> None:
        dev, self._dev, self._g = self._dev, None, None
        if dev is not None:
            disconnect(dev)

    def describe(self) -> dict[str, Any]:
        """Backend, controller (model, serial number, firmware), checked channels, link, limits and calibration."""
        s = self.settings
        stats = self.link.stats()
        ident = self.identity
        return {
            "backend": self.backend,
            "controller": self.idn,
            "model": self.model.name if self.model else None,
            "identity": ident.as_dict() if ident else None,
            "address": s.address(),
            "settings": s.model_dump(mode="json"),
            "channels": self.channels or None,
            "controller_travel_m": list(self.controller_travel_m) if self.controller_travel_m else None,
            "limits": self.limits.model_dump(mode="json"),
            "analog_target": self.analog_target,
            "force_channel_parameters": self.force_channel_parameters or None,
            "link_check": self.link_check.model_dump() if self.link_check else None,
            "link": stats.model_dump() if stats else None,
            "fault": self.fault,
            "recoveries": self.recoveries,
            "reconnects": self.reconnects,
            "last_recovery": self.last_recovery,
            "calibration": self.calibration.model_dump(mode="json"),
        }

    # -- link -----------------------------------------------------------------------------
    def check_link(self, period_s: float | None = None, ticks: int | None = None) -> LinkStats:
        """Time `ticks` hold ticks (read + MOV of the present target); RigError if too slow for period_s."""
        self._require_link()
        if self._held:
            raise RigError("GCS rig is stopped; re-arm it before checking the link")
        period = period_s or self.period_s
        timer = LinkTimer(ticks or self.settings.check_ticks)
        for _ in range(ticks or self.settings.check_ticks):
            t0 = time.perf_counter()
            self.read()
            self.command(self._target_m)
            timer.add(time.perf_counter() - t0)
        self._check_error()
        stats = timer.stats()
        assert stats is not None
        self.link_check = stats
        require_fast_link(stats, period, self.settings.link_budget, f"the GCS link ({self.settings.address()})")
        return stats

    def _check_error(self) -> None:
        try:
            code = self._error_code()
        except Exception as exc:  # noqa: BLE001
            raise self._lose_link("asking ERR?", exc) from exc
        if code:
            raise self._raise_fault(f"GCS controller reports error {code}: {_translate(code)}")

    def _lose_link(self, doing: str, exc: BaseException) -> RigError:
        """A failure of the link itself: the rig holds and reads nothing until recover()."""
        why = _why(exc) if not isinstance(exc, RigError) else str(exc)
        message = f"lost the GCS controller at {self.settings.address()} while {doing}: {why}"
        self._link_fault = message
        return self._raise_fault(message)

    def _raise_fault(self, message: str) -> RigError:
        self.fault = message
        self._held = True
        return RigError(message)


def _channel_list(channels: tuple[int, ...] | list[int] | None) -> str:
    if not channels:
        return "none"
    chans = sorted(channels)
    if len(chans) > 2 and chans == list(range(chans[0], chans[-1] + 1)):
        return f"{chans[0]}–{chans[-1]}"
    return ", ".join(str(c) for c in chans)
