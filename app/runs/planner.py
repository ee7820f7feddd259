"""The one place a run request becomes a validated plan: manual runs, queue items, sequence files and the client.

`RunPlanner.plan` checks the sample (it exists, has a measured length), resolves the protocol (given
or saved) and checks it against the rig, takes the calibrated K_c, plans the controller (`auto`'s
prior and probe; the paper's MEC in place of `auto` on the paper's twin), builds it for the rig's
period and travel, and runs admission (`controller.prediction.admit`). A queue validates each of
its items here when it is created, and the manager again when the item starts, so the two can
refuse nothing differently. Errors are domain errors with the field's location under `loc`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from controller import (
    ControllerDesignError,
    ControllerKind,
    ControllerSettings,
    Program,
    TwoDofController,
    build_controller,
)
from controller.prediction import Admission, admit
from controller.robust import AutoController
from controller.strain import StrainController
from controller.stability import Compliance, fibril_stiffness_n_per_m, kelvin_voigt_compliance

from .. import calibrations
from ..control_plan import MODULUS_RANGE_PA, plan_controller, probe_note
from ..errors import Conflict, NotFound, Unprocessable
from ..loop import RigInfo
from ..protocols import AnyProtocol, ProtocolError, StrainProtocol, check_for_rig, protocol_adapter, strain_controlled
from ..storage.models import Sample, SavedProtocol
from ..units import PA_PER_MPA

Loc = tuple[str | int, ...]


@dataclass(frozen=True)
class SafetyDefaults:
    """Console-wide safety settings (SI) that every run gets unless its protocol tightens them."""

    strain_max: float = 0.6
    slew_max_m_per_s: float = 2e-3
    retract_m_per_s: float = 2e-6
    stuck_ticks: int = 500
    modulus_range_pa: tuple[float, float] = MODULUS_RANGE_PA
    """Young's modulus a fibril may show during a test (toe of a soft fibril to a dry one), for admission and auto's prior."""
    overshoot_limit_pct: float | None = 10.0
    """largest predicted raw overshoot of a step a run is admitted with [% of the step] (None: stability only)."""


@dataclass(frozen=True)
class RigOpDefaults:
    """The rig operations' defaults (SI): speeds, rates and the criteria of tare and find slack."""

    jog_m_per_s: float = 10e-6
    return_m_per_s: float = 10e-6
    unload_n_per_s: float = 1e-6
    unload_loop_gain: float = 0.5
    """the unload's integral gain times the stiffest loop it may meet (cantilever and fibril in series): < 1, no overshoot."""
    unload_max_m_per_s: float = 10e-6
    unload_tolerance_n: float = 5e-9
    unload_settle_ticks: int = 200
    unload_timeout_s: float = 60.0
    tare_ticks: int = 500
    tare_max_std_n: float = 10e-9
    """at rest: the readings' standard deviation at most this (the twin's noise is 3 nN)."""
    tare_max_drift_n: float = 3e-9
    """at rest: the means of the window's two halves at most this apart."""
    tare_max_offset_n: float = 0.1e-6
    """a mean further from zero than this is a loaded fibril, not an offset: refused."""
    slack_backoff_m: float = 5e-6
    slack_m_per_s: float = 1e-6
    slack_baseline_ticks: int = 300
    slack_window_ticks: int = 20
    slack_k_sigma: float = 5.0
    slack_min_threshold_n: float = 1e-9
    slack_max_travel_m: float = 30e-6
    approach_m_per_s: float = 5e-6
    """the gentle start's rate is the sample's stiffness (E at the middle of the range) times this speed."""
    approach_default_n_per_s: float = 1e-6
    approach_min_n_per_s: float = 0.1e-6
    approach_max_n_per_s: float = 5e-6


@dataclass(frozen=True)
class RunPlan:
    """A run request that passed every check: what the manager needs to store the run and start the loop."""

    sample: Sample
    protocol: AnyProtocol
    program: Program
    controller: ControllerSettings
    """the planned settings (auto's prior and probe placed), as stored with the run."""
    built: TwoDofController | AutoController | StrainController
    kc_n_per_m: float
    calibration: dict[str, Any]
    admission: dict[str, Any] | None
    note: str | None
    """what the operator should know about the controller (a probe that cannot run, auto given way on the paper twin)."""
    override: dict[str, Any] | None = None
    """set when the sample is marked ruptured and the request said allow_ruptured: what was overridden (stored as an event)."""

    @property
    def controller_kind(self) -> str:
        """What the run stores as its controller: "strain" for a strain protocol, else the force controller's kind."""
        return "strain" if isinstance(self.built, StrainController) else self.controller.kind.value

    def controller_document(self) -> dict[str, Any]:
        """The controller as stored with the run: the strain controller's tuning, or the force controller's settings."""
        if isinstance(self.built, StrainController):
            return {"kind": "strain", "strain": self.built.tuning.model_dump(mode="json")}
        return self.controller.model_dump(mode="json")


def sample_snapshot(s: Sample) -> dict[str, Any]:
    """What a run keeps of its sample (SI)."""
    return {
        "id": s.id, "label": s.label, "species": s.species, "tissue": s.tissue, "donor_age": s.donor_age,
        "diameter_m": s.diameter_m, "diameter_uncertainty_m": s.diameter_uncertainty_m,
        "diameter_method": s.diameter_method, "length_m": s.length_m, "notes": s.notes,
        "ruptured_at": s.ruptured_at.isoformat() if s.ruptured_at else None, "ruptured_run_id": s.ruptured_run_id,
    }


def ruptured_message(s: Sample) -> str:
    """Why a run on a sample marked ruptured is refused, and the two ways past it."""
    by = f"in run {s.ruptured_run_id}" if s.ruptured_run_id is not None else "by the operator"
    when = s.ruptured_at.strftime("%Y-%m-%d %H:%M:%S UTC") if s.ruptured_at else "earlier"
    return (f"sample {s.label!r} is marked ruptured ({by}, {when}): a broken fibril is not tested again. If it is "
            f"intact, clear the mark (PATCH /api/samples/{s.id} with {{\"ruptured\": false}}), or start this run with "
            "allow_ruptured: true")


def controller_for_rig(controller: ControllerSettings, rig: RigInfo, loc: Loc) -> TwoDofController | AutoController:
    """The controller built for this rig's period and travel; 422 at `loc` + nominal if its filters cannot run."""
    try:
        return build_controller(controller, rig.period_s, rig.limits.x_min_m, rig.limits.x_max_m)
    except ControllerDesignError as exc:
        raise Unprocessable(loc + ("nominal",), f"refused: {exc}. Choose another nominal model (K_c, K_f, D_f, M_f), "
                            "or a controller that does not run this filter (2dof runs no estimator, fb neither)") from exc


def paper_twin_fibril(info: dict[str, Any]) -> Compliance | None:
    """The paper twin's own true fibril C(s) = 1/(M s² + D s + K) from its description; None on any other rig."""
    twin = info.get("twin")
    if not isinstance(twin, dict) or twin.get("fibril_model") != "paper":
        return None
    fib = twin.get("fibril") or {}
    g = 1.0 + float(twin.get("model_error", 0.0))
    return kelvin_voigt_compliance(float(fib["kf_n_per_m"]) * g, float(fib["df_ns_per_m"]) * g, float(fib["mf_kg"]) * g)


@functools.lru_cache(maxsize=256)
def _admit_cached(controller: ControllerSettings, kf_lo: float, kf_hi: float, kc: float, period_s: float, limit: float,
                  fibril: tuple[tuple[float, ...], tuple[float, ...]] | None) -> Admission:
    """`admit`, remembered: the same sample, controller and cantilever are judged once (a prediction costs ~0.5 s)."""
    return admit(controller, kf_lo, kf_hi, kc, period_s, overshoot_limit_pct=limit, fibril=fibril)


_PAPER_NOTE = ("the paper's twin runs the paper's 2dof-mec in place of auto (auto assumes a fibril no stiffer than its "
               "elastic spring at any frequency; this one has a damper in parallel)")


STRAIN_KF_PER_KC_MAX = 2.0
"""Strain control refuses a fibril that may be stiffer than this many cantilevers (docs/controllers.md#strain-control)."""


class RunPlanner:
    """Turns run requests into `RunPlan`s for one rig, under the console's safety defaults."""

    def __init__(self, rig: RigInfo, safety: SafetyDefaults, rig_name: str) -> None:
        self.rig = rig
        self.safety = safety
        self.rig_name = rig_name

    def plan(self, s: Session, sample_id: int, protocol: AnyProtocol | None, protocol_id: int | None,
             controller: ControllerSettings, loc: Loc = ("body",), allow_ruptured: bool = False) -> RunPlan:
        """Validate a request in session `s`; NotFound, Conflict or Unprocessable (located under `loc`) if it cannot run.

        A sample marked ruptured is refused (409) unless `allow_ruptured`; the plan then carries the override.
        """
        where = "" if loc == ("body",) else f"{'.'.join(str(p) for p in loc[1:])}: "
        if protocol is not None and protocol_id is not None:
            raise Unprocessable(loc + ("protocol_id",), "give a protocol or a protocol_id, not both")
        sample = s.get(Sample, sample_id)
        if sample is None:
            raise NotFound(f"{where}sample {sample_id} does not exist")
        if not sample.length_m:
            raise Unprocessable(loc + ("sample_id",),
                                f"sample {sample.label!r} has no measured length; set length_um before running a test")
        override = None
        if sample.ruptured_at is not None:
            if not allow_ruptured:
                raise Conflict(where + ruptured_message(sample))
            override = {"allow_ruptured": True, "ruptured_at": sample.ruptured_at.isoformat(),
                        "ruptured_run_id": sample.ruptured_run_id}
        if protocol is None:
            if protocol_id is None:
                raise Unprocessable(loc + ("protocol",), "give a protocol or a protocol_id")
            saved = s.get(SavedProtocol, protocol_id)
            if saved is None:
                raise NotFound(f"{where}protocol {protocol_id} does not exist")
            protocol = protocol_adapter.validate_python(saved.document)
        try:
            program = check_for_rig(protocol, self.rig.limits.force_max_n, self.rig.period_s, loc + ("protocol",))
        except ProtocolError as exc:
            raise Unprocessable(exc.loc, exc.message) from exc
        info = self.rig.describe()
        kc, calibration = calibrations.snapshot(s, self.rig_name, info)
        if strain_controlled(protocol):
            assert isinstance(protocol, StrainProtocol)
            return self._plan_strain(sample, protocol, program, controller, kc, calibration, loc, override)
        note = None
        paper = paper_twin_fibril(info)
        if controller.kind is ControllerKind.AUTO and paper is not None:
            # auto does not hold the paper twin's parallel-damper fibril; that twin reproduces the paper.
            controller = controller.model_copy(update={"kind": ControllerKind.TWO_DOF_MEC})
            note = _PAPER_NOTE
        controller = plan_controller(controller, sample.diameter_m, sample.length_m, kc, program,
                                     self.safety.modulus_range_pa[1])
        built = controller_for_rig(controller, self.rig, loc + ("controller",))
        admission = self._admit(sample, controller, kc, paper, loc + ("controller",))
        return RunPlan(sample, protocol, program, controller, built, kc, calibration, admission,
                       note or probe_note(controller, program), override)

    def _plan_strain(self, sample: Sample, protocol: StrainProtocol, program: Program, controller: ControllerSettings,
                     kc: float, calibration: dict[str, Any], loc: Loc, override: dict[str, Any] | None) -> RunPlan:
        """A strain protocol's plan: the strain controller on the calibrated K_c and the sample's L0; no admission
        (its loops are stable at every K_c/K_f ratio, docs/controllers.md#strain-control)."""
        assert sample.length_m
        peak = protocol.peak_strain_pct() / 100.0
        if peak > self.safety.strain_max:
            raise Unprocessable(loc + ("protocol", "levels_pct" if protocol.kind == "relaxation" else "upper_pct"),
                                f"the protocol reaches {peak * 100:g} % strain, above the console's strain limit of "
                                f"{self.safety.strain_max * 100:g} %")
        if sample.diameter_m:
            kf_max = fibril_stiffness_n_per_m(sample.diameter_m, sample.length_m, self.safety.modulus_range_pa[1])
            if kf_max > STRAIN_KF_PER_KC_MAX * kc:
                raise Unprocessable(loc + ("protocol",), f"refused: this fibril may be up to {kf_max:.3g} N/m stiff (E up to "
                                    f"{self.safety.modulus_range_pa[1] / PA_PER_MPA:.0f} MPa), more than "
                                    f"{STRAIN_KF_PER_KC_MAX:g} × the cantilever's {kc:.3g} N/m: strain control's deflection "
                                    "loop would overshoot a strain step by more than about 3 %. Use a stiffer cantilever")
        try:
            built = StrainController(protocol.control, kc, sample.length_m, self.rig.period_s,
                                     self.rig.limits.x_min_m, self.rig.limits.x_max_m, program)
        except ValueError as exc:
            raise Unprocessable(loc + ("protocol", "control"), f"refused: {exc}") from exc
        note = "strain control: the piezo holds the fibril's extension x_p − f/K_c; the force controller is not used"
        if controller.kind is not ControllerKind.AUTO:
            note += f" (the request named {controller.kind.value})"
        return RunPlan(sample, protocol, program, controller, built, kc, calibration, None, note, override)

    def _admit(self, sample: Sample, controller: ControllerSettings, kc_n_per_m: float, paper: Compliance | None,
               loc: Loc) -> dict[str, Any] | None:
        """Refuse a controller predicted unstable, or to overshoot past the limit, on this fibril (E range, calibrated K_c).

        On the paper's twin the prediction is made on the twin's own Kelvin–Voigt fibril, for stability
        only: that twin reproduces the paper (its controllers' 13–14 % feed-forward spike included), it
        is no fibril to protect. Returns the admission's summary (stored with the run), None for a
        sample without a geometry on any other rig.
        """
        if paper is None and not (sample.diameter_m and sample.length_m):
            return None
        e_lo, e_hi = self.safety.modulus_range_pa
        limit = math.inf if paper is not None or self.safety.overshoot_limit_pct is None else self.safety.overshoot_limit_pct
        try:
            if paper is not None:
                kf = float(paper[1][-1])
                report = _admit_cached(controller, kf, kf, kc_n_per_m, self.rig.period_s, limit,
                                       (tuple(paper[0]), tuple(paper[1])))
            else:
                assert sample.diameter_m and sample.length_m
                k_lo = fibril_stiffness_n_per_m(sample.diameter_m, sample.length_m, e_lo)
                k_hi = fibril_stiffness_n_per_m(sample.diameter_m, sample.length_m, e_hi)
                report = _admit_cached(controller, k_lo, k_hi, kc_n_per_m, self.rig.period_s, limit, None)
        except ValueError as exc:  # numpy's LinAlgError included: the linearised loop has no finite matrix
            raise Unprocessable(loc, f"refused: the stability check cannot evaluate this controller for this fibril "
                                f"({exc}); choose a nominal model closer to the fibril") from exc
        if not report.admitted:
            where = ("on the paper's twin" if paper is not None else
                     f"(E = {e_lo / PA_PER_MPA:.0f}–{e_hi / PA_PER_MPA:.0f} MPa over this sample's geometry)")
            raise Unprocessable(loc, f"refused: {report.message} {where}. Choose the controller auto, or a nominal "
                                "model closer to this fibril")
        return {"message": report.message, "worst_overshoot_pct": report.worst_overshoot_pct,
                "overshoot_limit_pct": None if math.isinf(limit) else limit,
                "modulus_range_pa": None if paper is not None else [e_lo, e_hi]}
