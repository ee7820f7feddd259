"""The simulated twin of the tensile rig."""

from .paper_plant import LinearFibrilParams, PaperPlant, PiezoParams
from .twin import Plant, SensorParams, SimulatedRig, TwinParams

__all__ = ["LinearFibrilParams", "PaperPlant", "PiezoParams", "Plant", "SensorParams", "SimulatedRig", "TwinParams"]
