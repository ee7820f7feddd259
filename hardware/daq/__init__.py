"""Rig backend on an NI-DAQmx card: analog output to the piezo amplifier, analog inputs for monitor and force."""

from .io import DaqIO, NidaqmxIO
from .rig import DaqRig
from .settings import DaqSettings

__all__ = ["DaqIO", "DaqRig", "DaqSettings", "NidaqmxIO"]
