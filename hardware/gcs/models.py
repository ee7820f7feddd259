"""What the GCS backend knows about each PI controller model: identity, and which input signal channels are what.

On a PI digital piezo controller the force sensor's voltage has to go to an *analog input*: an
input signal channel that is an axis' position sensor reads that axis' own sensor, so a force
read from it is a position. And "ADC Channel for Target" (parameter 0x06000500) lets an analog
input drive an axis' target; 0 disables that. The table below says, per model, which channels
are position sensors and which are analog inputs, and where that is documented.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ANALOG_TARGET_PARAM = 0x06000500
"""'ADC Channel for Target' of a logical axis: the input signal channel that drives its target; 0 disables it."""

SEE_MANUAL = "see the controller's user manual"


@dataclass(frozen=True)
class ControllerModel:
    """Channel layout of one controller model."""

    name: str
    position_sensors: tuple[int, ...]
    """input signal channels that are the axes' position sensors."""
    analog_inputs: tuple[int, ...] | None
    """input signal channels that are analog inputs; None: every channel `TSC?` reports after the position sensors."""
    layout_source: str
    """where the layout is documented (manual and page), in the manual's terms."""
    target_source: str
    """where 'ADC Channel for Target' is documented."""

    def analog(self, channels: int) -> tuple[int, ...]:
        """The analog inputs of a controller that reports `channels` input signal channels (`TSC?`)."""
        if self.analog_inputs is not None:
            return tuple(c for c in self.analog_inputs if c <= channels)
        return tuple(c for c in range(1, channels + 1) if c not in self.position_sensors)


_E727 = "E-727 user manual E727T0005 (2019-06-28)"

MODELS: dict[str, ControllerModel] = {
    "E-709": ControllerModel(
        "E-709",
        position_sensors=(1,),
        analog_inputs=(2,),
        layout_source="input signal channel 1 is the axis' position sensor, channel 2 the analog input line of the "
        f"I/O socket; {SEE_MANUAL}",
        target_source=SEE_MANUAL,
    ),
    "E-727": ControllerModel(
        "E-727",
        position_sensors=(1, 2, 3),
        analog_inputs=(4, 5, 6, 7),
        layout_source="input signal channels 4 to 7 are the analog input lines of the 'Analog I/O' socket "
        f"({_E727}, 'Use as Control Value Generation Source', p. 90, and 'Deactivation of Unused Analog Input "
        "Lines', p. 92); channels 1 to 3 are the axes' sensor channels (identifiers: 'Axes, Channels, Functional "
        "Elements', p. 22)",
        target_source=f"'ADC Channel for Target; if 0, then the analog control input is disabled for the axis' ({_E727}, p. 93)",
    ),
    "E-754": ControllerModel(
        "E-754",
        position_sensors=(1,),
        analog_inputs=None,
        layout_source=f"input signal channel 1 is the axis' position sensor; for its analog inputs {SEE_MANUAL}",
        target_source=SEE_MANUAL,
    ),
}

_MODEL_RE = re.compile(r"\bE-(\d{3})")


@dataclass(frozen=True)
class Identity:
    """The fields of a PI controller's `*IDN?` answer: vendor, model, serial number, firmware."""

    idn: str
    vendor: str
    model: str
    serial_number: str
    firmware: str

    @property
    def family(self) -> str | None:
        """The model family the table knows ('E-727' for 'E-727.3CDA'), or None."""
        m = _MODEL_RE.search(self.model) or _MODEL_RE.search(self.idn)
        name = f"E-{m.group(1)}" if m else None
        return name if name in MODELS else None

    def as_dict(self) -> dict[str, str]:
        return {"vendor": self.vendor, "model": self.model, "serial_number": self.serial_number, "firmware": self.firmware}


def identify(idn: str) -> Identity:
    """Split `*IDN?` ('(c)2024 Physik Instrumente (PI) GmbH & Co. KG, E-709.CRG, 0123456789, 01.240')."""
    parts = [p.strip() for p in idn.strip().split(",")]
    if len(parts) >= 4:
        vendor, model, serial, firmware = ", ".join(parts[:-3]), parts[-3], parts[-2], parts[-1]
    else:
        vendor, model, serial, firmware = idn.strip(), "", "", ""
    return Identity(idn.strip(), vendor, model, serial, firmware)


def looks_like_identity(line: str) -> bool:
    """True for a line that is some controller's `*IDN?` answer (not a query's `item=value`)."""
    return "=" not in line and ("Physik Instrumente" in line or bool(_MODEL_RE.search(line)))
