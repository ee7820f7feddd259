"""Analysis of finished runs: creep compliance and fits, DMA moduli, step metrics with strain, a ramp's stress–strain.

Pure functions of a run's record (t_s, f_n, x_p_m arrays), its force program and the sample's
geometry and cantilever calibration; results are dataclasses in SI units with `as_dict()` for
JSON and carry `ANALYSIS_VERSION`. `RunResults` is the document stored with a run (its whole-record
figures, the analysis, what stopped it), versioned by `RESULTS_VERSION`.
"""

from ._common import ANALYSIS_VERSION, AnalysisError
from .creep import CreepFit, CreepResult, CreepTiming, PronyFit, Recovery, analyze_creep
from .dma import DmaPoint, DmaResult, SineWindow, analyze_dma, sine_windows
from .record import RESULTS_VERSION, RunResults, record_figures
from .step import StepResult, analyze_step
from .tensile import RupturePoint, TensileResult, analyze_tensile, rupture_point

__all__ = [
    "ANALYSIS_VERSION", "AnalysisError", "CreepFit", "CreepResult", "CreepTiming", "DmaPoint", "DmaResult",
    "PronyFit", "RESULTS_VERSION", "Recovery", "RunResults", "SineWindow", "StepResult", "analyze_creep", "analyze_dma",
    "RupturePoint", "TensileResult", "analyze_step", "analyze_tensile", "record_figures", "rupture_point", "sine_windows",
]
