"""Rigs behind one contract: the simulated twin and real device backends.

Nothing here knows about HTTP, the database or the control law.
"""

from .rig import Rig, RigError, RigLimits

__all__ = ["Rig", "RigError", "RigLimits"]
