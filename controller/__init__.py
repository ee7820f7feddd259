"""Pure numerics of force control: filters, PI, the paper's three controllers, command programs, step metrics.

Nothing here does I/O or knows about threads, HTTP, the database or any device.
"""

from .commands import Hold, Program, Ramp, Segment, Sine, creep, ramp, sine, step
from .laws import ControllerDesignError, ForceController, TwoDofController, build_controller
from .metrics import SmoothedStepMetrics, StepMetrics, WindowError, step_metrics
from .params import ControllerKind, ControllerSettings, NominalModel, PIGains

__all__ = [
    "ControllerDesignError", "ControllerKind", "ControllerSettings", "ForceController", "Hold", "NominalModel", "PIGains",
    "Program", "Ramp", "Segment", "Sine", "SmoothedStepMetrics", "StepMetrics", "TwoDofController", "WindowError",
    "build_controller", "creep", "ramp", "sine", "step", "step_metrics",
]
