"""The simulated twin of the tensile rig."""

from .fibril_plant import FibrilPlant, RealisticFibrilParams
from .paper_plant import LinearFibrilParams, PaperPlant, PiezoParams
from .twin import Plant, SensorParams, SimulatedRig, TwinParams, sample_twin_params

__all__ = [
    "FibrilPlant", "LinearFibrilParams", "PaperPlant", "PiezoParams", "Plant", "RealisticFibrilParams",
    "SensorParams", "SimulatedRig", "TwinParams", "sample_twin_params",
]
