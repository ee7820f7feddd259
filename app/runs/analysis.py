"""Analysis of a stored run by its kind: step metrics with strain, creep compliance and fits, DMA moduli,
a ramp's stress–strain figures; and, for every run that ended ruptured, the rupture point.

Runs on the recorder thread when a run ends and again on request (`POST /api/runs/{id}/analyze`);
the result carries the analysis version so stored results can be told apart and redone.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from ..analysis import ANALYSIS_VERSION, AnalysisError, analyze_creep, analyze_dma, analyze_step, analyze_tensile
from ..analysis._common import to_jsonable
from ..analysis.uncertainty import UncertaintyInputs, propagate
from ..analysis.cyclic import analyze_cyclic
from ..analysis.relaxation import analyze_relaxation
from ..analysis.step import force_step_metrics
from ..analysis.tensile import rupture_point
from ..loop import COL
from ..protocols import protocol_adapter
from hardware import Calibration


def uncertainty_inputs(sample: dict[str, Any], calibration: dict[str, Any] | None) -> UncertaintyInputs:
    """The relative uncertainties of a run's diameter and calibration, from its sample and calibration snapshots.

    A calibration record gives u(K_eff)/K_eff and the InvOLS's (or a force sensitivity's given as it is); a rig
    model's K_c (a twin without a record) and a sample without `diameter_uncertainty_m` state none (counted exact,
    and left out of `stated`).
    """
    stated: list[str] = []
    d, ud = sample.get("diameter_m"), sample.get("diameter_uncertainty_m")
    d_rel = 0.0
    if d and ud is not None:
        d_rel = float(ud) / float(d)
        stated.append("diameter")
    kc_rel = sens_rel = 0.0
    from_invols = True
    if calibration and calibration.get("source") == "record":
        fields = {k: v for k, v in calibration.items() if k in Calibration.model_fields}
        try:
            cal = Calibration.model_validate(fields)
        except ValueError:
            cal = None
        if cal is not None:
            kc_rel = cal.kc_effective_relative_uncertainty()
            stated.append("kc")
            inv = cal.invols_relative_uncertainty()
            if inv is not None:
                sens_rel = inv
                stated.append("invols")
            else:
                from_invols = False
                if cal.force_sensitivity_uncertainty_n_per_v is not None:
                    sens_rel = cal.force_sensitivity_uncertainty_n_per_v / abs(cal.force_sensitivity_n_per_v)
                    stated.append("force_sensitivity")
    return UncertaintyInputs(diameter_rel=d_rel, kc_rel=kc_rel, sensitivity_rel=sens_rel,
                             force_from_invols=from_invols, stated=tuple(stated))


def analyze_run(kind: str, protocol: dict[str, Any], rows: NDArray[np.float64], sample: dict[str, Any],
                kc_n_per_m: float, rupture_seq: int | None = None,
                calibration: dict[str, Any] | None = None) -> dict[str, Any]:
    """The analysis of a run's rows, or {"error": ...} saying why there is none.

    `rupture_seq` is the tick at which the rupture detector fired (a run that ended ruptured): the
    analysis then carries the rupture point (`rupture`, force and strain at the break) whatever its
    kind and whether or not the rest could be analysed, and a ramp's figures end at that break.
    """
    out: dict[str, Any] = {"version": ANALYSIS_VERSION, "kind": kind, "kc_n_per_m": kc_n_per_m}
    d, length = sample.get("diameter_m"), sample.get("length_m")
    if rows.shape[0] < 10:
        return {**out, "error": "too few ticks stored to analyse"}
    try:
        program = protocol_adapter.validate_python(protocol).program()
    except ValidationError as exc:  # stored before a rule was added (e.g. DMA frequencies out of order)
        return {**out, "error": f"the run's stored protocol is no longer accepted: {exc.errors()[0]['msg']}"}
    t, f, x = rows[:, COL["t_s"]], rows[:, COL["f_n"]], rows[:, COL["x_p_m"]]
    if rupture_seq is not None:
        # The strain the loop recorded, from the run's own reference (its start at rest, or the sample's slack):
        # the rows given may begin after the gentle start's approach, where a zero at the first row would sit loaded.
        strain = rows[:, COL["strain"]] if length else None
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
                                          kc_n_per_m=kc_n_per_m, rupture_seq=rupture_seq, strain=rows[:, COL["strain"]])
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
    doc = {**out, **result.as_dict()}
    inputs = uncertainty_inputs(sample, calibration)
    doc["uncertainty"] = to_jsonable(propagate(kind, doc, inputs, reference_stress_pa=float(f[0]) / result.area_m2))
    return doc
