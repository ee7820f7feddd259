"""What a test's controller is built from: the prior nominal of a sample, where `auto` probes, the default E range.

The console's runs and `fibril simulate` both plan their controller here, so the two cannot
drift: `prior_settings` puts the stiffest fibril a sample can be (its geometry at the top of the
E range, with the calibrated K_c) in the nominal of `auto`, and `with_probe` places the probe
inside the program's preload hold.
"""

from __future__ import annotations

import math

from controller import ControllerKind, ControllerSettings, Hold, NominalModel, Program
from controller.stability import sample_nominal

MODULUS_RANGE_PA: tuple[float, float] = (30e6, 3000e6)
"""Young's modulus a fibril may show in a test (toe of a soft hydrated fibril to a dry one) [Pa]."""

PROBE_MARGIN_S = 0.15
"""Time the tuned loop has between the probe's end and the end of the preload hold [s]."""


def prior_settings(settings: ControllerSettings, diameter_m: float | None, length_m: float | None,
                   kc_n_per_m: float, modulus_max_pa: float = MODULUS_RANGE_PA[1]) -> ControllerSettings:
    """`auto`'s settings with the prior nominal: the sample's geometry at `modulus_max_pa`, the calibrated K_c.

    The paper's controllers and a sample without a geometry keep the nominal they were given
    (with the calibrated K_c for `auto`).
    """
    if settings.kind is not ControllerKind.AUTO:
        return settings
    if diameter_m and length_m:
        nominal = sample_nominal(diameter_m, length_m, modulus_max_pa, kc_n_per_m=kc_n_per_m)
    else:
        nominal = settings.nominal.model_copy(update={"kc_n_per_m": kc_n_per_m})
    return settings.model_copy(update={"nominal": nominal})


def preload_hold_s(program: Program) -> float:
    """Length of the hold the program starts with (0 if it starts with anything else) [s]."""
    first = program.segments[0]
    if not isinstance(first, Hold):
        return 0.0
    total = 0.0
    for seg in program.segments:
        if not isinstance(seg, Hold) or seg.force_n != first.force_n:
            break
        total += seg.duration_s
    return total


def with_probe(settings: ControllerSettings, program: Program) -> ControllerSettings:
    """`auto`'s settings with its probe placed to end `PROBE_MARGIN_S` before the preload hold ends.

    A probe time already set is kept; a preload hold too short for the probe turns the probe off
    (the loop then runs on the prior nominal: stable, slower).
    """
    tun = settings.auto
    if settings.kind is not ControllerKind.AUTO or not tun.probe or tun.probe_at_s is not None:
        return settings
    hold = preload_hold_s(program)
    start = hold - PROBE_MARGIN_S - tun.probe_max_s
    if start < 0:
        return settings.model_copy(update={"auto": tun.model_copy(update={"probe": False})})
    return settings.model_copy(update={"auto": tun.model_copy(update={"probe_at_s": math.floor(start * 1e3) / 1e3})})


def probe_note(settings: ControllerSettings, program: Program) -> str | None:
    """Why `auto` will not probe in this program (None when it will, or for the paper's controllers)."""
    if settings.kind is not ControllerKind.AUTO:
        return None
    if not settings.auto.probe:
        return "the probe is off: the loop runs on the prior nominal (stable, slower)"
    need = PROBE_MARGIN_S + settings.auto.probe_max_s
    if settings.auto.probe_at_s is None and preload_hold_s(program) < need:
        return (f"the preload hold is shorter than the {need:g} s the probe needs: the loop runs on the prior nominal "
                "(stable, slower); hold the preload longer to identify the fibril")
    return None


def identified_nominal(kc_n_per_m: float, fibril_stiffness_n_per_m: float) -> NominalModel:
    """A paper-style nominal (K_f with the paper's D_f/K_f and M_f/K_f time constants) from an identified stiffness."""
    base = NominalModel()
    return NominalModel(kc_n_per_m=kc_n_per_m, kf_n_per_m=fibril_stiffness_n_per_m,
                        df_ns_per_m=fibril_stiffness_n_per_m * base.df_ns_per_m / base.kf_n_per_m,
                        mf_kg=fibril_stiffness_n_per_m * base.mf_kg / base.kf_n_per_m)


def plan_controller(settings: ControllerSettings, diameter_m: float | None, length_m: float | None, kc_n_per_m: float,
                    program: Program, modulus_max_pa: float = MODULUS_RANGE_PA[1]) -> ControllerSettings:
    """The settings a run's controller is built from: `auto` with its prior nominal and its probe placed."""
    return with_probe(prior_settings(settings, diameter_m, length_m, kc_n_per_m, modulus_max_pa), program)
