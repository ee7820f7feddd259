"""Analysis of a stored run by its kind: step metrics with strain, creep compliance and fits, DMA moduli,
a ramp's stress–strain figures; and, for every run that ended ruptured, the rupture point.

Runs on the recorder thread when a run ends and again on request (`POST /api/runs/{id}/analyze`);
the result carries the analysis version so stored results can be told apart and redone.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..analysis import ANALYSIS_VERSION, AnalysisError, analyze_creep, analyze_dma, analyze_step, analyze_tensile
from ..analysis._common import to_jsonable
from ..analysis.cyclic import analyze_cyclic
from ..analysis.relaxation import analyze_relaxation
from ..analysis.step import force_step_metrics
from ..analysis.tensile import record_strain, rupture_point
from ..loop import COL
from ..protocols import protocol_adapter


def analyze_run(kind: str, protocol: dict[str, Any], rows: NDArray[np.float64], sample: dict[str, Any],
                kc_n_per_m: float, rupture_seq: int | None = None) -> dict[str, Any]:
    """The analysis of a run's rows, or {"error": ...} saying why there is none.

    `rupture_seq` is the tick at which the rupture detector fired (a run that ended ruptured): the
    analysis then carries the rupture point (`rupture`, force and strain at the break) whatever its
    kind and whether or not the rest could be analysed, and a ramp's figures end at that break.
    """
    out: dict[str, Any] = {"version": ANALYSIS_VERSION, "kind": kind, "kc_n_per_m": kc_n_per_m}
    d, length = sample.get("diameter_m"), sample.get("length_m")
    if rows.shape[0] < 10:
        return {**out, "error": "too few ticks stored to analyse"}
    program = protocol_adapter.validate_python(protocol).program()
    t, f, x = rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]]
    if rupture_seq is not None:
        strain = record_strain(f, x, kc_n_per_m, float(length)) if length else None
        out["rupture"] = to_jsonable(rupture_point(t, f, strain, rupture_seq))
    if not d or not length:
        missing = {**out, "error": "the sample needs a diameter and a length for stress and moduli"}
        if kind == "step":  # the force figures need no geometry
            try:
                missing["metrics"] = force_step_metrics(t, f, program).as_dict()
            except (AnalysisError, ValueError):
                pass
        return missing
    geometry = {"diameter_m": float(d), "length_m": float(length), "kc_n_per_m": kc_n_per_m}
    try:
        if kind == "ramp":
            result: Any = analyze_tensile(t, f, x, program, diameter_m=float(d), length_m=float(length),
                                          kc_n_per_m=kc_n_per_m, rupture_seq=rupture_seq)
        elif kind == "cyclic":
            result = analyze_cyclic(t, f, x, program, mode=str(protocol.get("mode", "strain")), diameter_m=float(d),
                                    length_m=float(length), kc_n_per_m=kc_n_per_m)
        elif kind == "relaxation":
            result = analyze_relaxation(t, f, x, program, diameter_m=float(d), length_m=float(length),
                                        kc_n_per_m=kc_n_per_m)
        elif kind in ("step", "creep", "dma"):
            analyse = {"step": analyze_step, "creep": analyze_creep, "dma": analyze_dma}[kind]
            result = analyse(t, f, x, program, **geometry)  # type: ignore[operator]
        else:
            return {**out, "error": f"no analysis for {kind} runs"}
    except (AnalysisError, ValueError, np.linalg.LinAlgError) as exc:
        return {**out, "error": str(exc)}
    return {**out, **result.as_dict()}
