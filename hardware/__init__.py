"""Rigs behind one contract: the simulated twin and real device backends.

Nothing here knows about HTTP, the database or the control law.
"""

from .calibration import Calibration, CalibrationError
from .link_timing import LinkStats
from .rig import Rig, RigError, RigLimits

__all__ = ["Calibration", "CalibrationError", "LinkStats", "Rig", "RigError", "RigLimits"]
