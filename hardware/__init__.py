"""Rigs behind one contract: the simulated twin and real device backends.

Nothing here knows about HTTP, the database or the control law.
"""

from .calibration import Calibration, CalibrationError
from .link_timing import LinkChecking, LinkStats
from .rig import ClockPaced, FibrilMount, Recovering, Rig, RigError, RigLimits

__all__ = ["Calibration", "CalibrationError", "ClockPaced", "FibrilMount", "LinkChecking", "LinkStats", "Recovering", "Rig",
           "RigError", "RigLimits"]
