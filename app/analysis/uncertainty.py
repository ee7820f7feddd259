"""First-order uncertainty of a run's stresses, moduli and compliances from its diameter and calibration.

Inputs (independent, each a relative standard uncertainty; docs/analysis.md, Uncertainty):

- e_d: the fibril's diameter d (the sample's `diameter_uncertainty_m`), A = πd²/4;
- e_K: the cantilever stiffness where the fibril pulls, K_eff (the calibration record's K_c with its
  load-position terms);
- e_S: the force sensor's other factor: the InvOLS when the record has one (F = K_eff · InvOLS · V),
  otherwise the force sensitivity given as it is (F = C · V).

They act on the analysis through three errors: the force scale e_F (every force is F·(1 + e_F)), the
cantilever deflection δ = F/K_c subtracted from the piezo position (δ·(1 + e_δ)), and the area
(A·(1 + 2 e_d)). With an InvOLS, e_F = e_K + e_S and e_δ = e_S (the deflection is InvOLS · V: it does not
depend on K); with a force sensitivity given as it is, e_F = e_S and e_δ = e_S − e_K.

Each figure Q has a first-order change dQ = a_F e_F + a_δ e_δ + a_d e_d worked out from its definition
(`Sensitivity`); u(Q)² = Σ_i (∂Q/∂e_i)² u_i² over the three independent inputs. The deflection term
enters through J_c = A/(K_c L0), the cantilever's compliance in stress–strain terms: a strain is the piezo
stroke less δ/L0, so a stress σ carries a deflection strain σ J_c.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class UncertaintyInputs:
    """The relative standard uncertainties of a run's inputs and how force and deflection depend on them."""

    diameter_rel: float = 0.0
    kc_rel: float = 0.0
    sensitivity_rel: float = 0.0
    force_from_invols: bool = True
    """True: F = K_eff · InvOLS · V (e_F = e_K + e_S, e_δ = e_S); False: F = C · V (e_F = e_S, e_δ = e_S − e_K)."""
    stated: tuple[str, ...] = ()
    """Which inputs the sample and the calibration state (the others count as exact)."""

    def as_dict(self) -> dict[str, object]:
        return {"diameter_rel": self.diameter_rel, "kc_rel": self.kc_rel, "sensitivity_rel": self.sensitivity_rel,
                "sensitivity": "invols" if self.force_from_invols else "force sensitivity",
                "stated": list(self.stated)}

    @property
    def force_rel(self) -> float:
        """u(F)/F."""
        return math.hypot(self.kc_rel, self.sensitivity_rel) if self.force_from_invols else self.sensitivity_rel


@dataclass(frozen=True)
class Sensitivity:
    """First-order change of one figure: dQ = force·e_F + deflection·e_δ + diameter·e_d (in Q's unit)."""

    force: float = 0.0
    deflection: float = 0.0
    diameter: float = 0.0

    def u(self, inputs: UncertaintyInputs) -> float:
        """Standard uncertainty of Q (its unit) from the independent inputs."""
        if inputs.force_from_invols:
            c_k, c_s = self.force, self.force + self.deflection
        else:
            c_k, c_s = -self.deflection, self.force + self.deflection
        return math.sqrt((self.diameter * inputs.diameter_rel) ** 2 + (c_k * inputs.kc_rel) ** 2
                         + (c_s * inputs.sensitivity_rel) ** 2)


def of_stress(sigma: float) -> Sensitivity:
    """σ = F/A: dσ = σ (e_F − 2 e_d)."""
    return Sensitivity(force=sigma, diameter=-2.0 * sigma)


def of_strain(deflection_strain: float) -> Sensitivity:
    """ε = (Δx_p − Δδ)/L0: dε = −(Δδ/L0) e_δ, with Δδ/L0 the deflection's share of the strain."""
    return Sensitivity(deflection=-deflection_strain)


def of_modulus(modulus: float, jc_per_pa: float) -> Sensitivity:
    """E = Δσ/Δε, Δε carrying Δσ·J_c of deflection: dE = E (e_F − 2 e_d) + E² J_c e_δ."""
    return Sensitivity(force=modulus, deflection=modulus * modulus * jc_per_pa, diameter=-2.0 * modulus)


def of_compliance(j: float, jc_per_pa: float) -> Sensitivity:
    """J = ε/σ: dJ = −J (e_F − 2 e_d) − J_c e_δ."""
    return Sensitivity(force=-j, deflection=-jc_per_pa, diameter=2.0 * j)


def of_scale(value: float) -> Sensitivity:
    """A figure that scales as a stress and takes no deflection term (a compliance unit's modulus, a viscosity)."""
    return of_stress(value)


def of_complex_modulus(e1: float, e2: float, jc_per_pa: float) -> tuple[Sensitivity, Sensitivity, Sensitivity, Sensitivity]:
    """E* = E′ + iE″ with J* = 1/E* = J*(1 − e_F + 2e_d) − J_c e_δ: dE* = E*(e_F − 2e_d) + E*² J_c e_δ.

    Returns the sensitivities of (E′, E″, |E*|, tan δ).
    """
    e_abs = math.hypot(e1, e2)
    d_e1 = Sensitivity(force=e1, deflection=jc_per_pa * (e1 * e1 - e2 * e2), diameter=-2.0 * e1)
    d_e2 = Sensitivity(force=e2, deflection=2.0 * jc_per_pa * e1 * e2, diameter=-2.0 * e2)
    d_abs = Sensitivity(force=e_abs, deflection=jc_per_pa * e1 * e_abs, diameter=-2.0 * e_abs)
    tan = e2 / e1 if e1 else 0.0
    d_tan = Sensitivity(deflection=tan * jc_per_pa * e_abs * e_abs / e1 if e1 else 0.0)
    return d_e1, d_e2, d_abs, d_tan


def relative(u: float, value: float | None) -> float | None:
    """u/|value| (None for a zero or missing value)."""
    return u / abs(value) if value else None


def _u(s: Sensitivity, inputs: UncertaintyInputs) -> float:
    return s.u(inputs)


def _num(v: object) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def cantilever_compliance_per_pa(a: dict[str, object]) -> float:
    """J_c = A/(K_c L0) [1/Pa] from an analysis document's area, K_c and length."""
    area, kc, length = _num(a.get("area_m2")), _num(a.get("kc_n_per_m")), _num(a.get("length_m"))
    if not (area and kc and length):
        raise ValueError("the analysis names no area, K_c and length")
    return area / (kc * length)


def _step(a: dict[str, object], inp: UncertaintyInputs, jc: float) -> dict[str, object]:
    out: dict[str, object] = {}
    ds, de, e = _num(a.get("stress_step_pa")), _num(a.get("strain_step")), _num(a.get("secant_modulus_pa"))
    if ds is not None:
        out["stress_step_u_pa"] = _u(of_stress(ds), inp)
        out["strain_step_u"] = _u(of_strain(ds * jc), inp)
    if e is not None and ds is not None and de:
        # Δε carries ΔF/(K_c L0) = Δσ J_c of deflection: dE = E(e_F − 2e_d) + E (Δσ J_c/Δε) e_δ.
        out["secant_modulus_u_pa"] = _u(Sensitivity(force=e, deflection=e * ds * jc / de, diameter=-2.0 * e), inp)
    return out


def _ramp(a: dict[str, object], inp: UncertaintyInputs, jc: float, reference_stress_pa: float) -> dict[str, object]:
    out: dict[str, object] = {}
    e = _num(a.get("modulus_pa"))
    if e is not None:
        out["modulus_u_pa"] = _u(of_modulus(e, jc), inp)
    for name in ("yield_stress_pa", "ultimate_stress_pa", "stress_at_break_pa"):
        v = _num(a.get(name))
        if v is not None:
            out[name.replace("_pa", "_u_pa")] = _u(of_stress(v), inp)
    # The inelastic strain p = ε − (σ − b)/E of the yield criterion does not change with e_F, e_d or e_δ (the
    # modulus line moves with the curve), so the yield is the same tick: its strain takes the deflection term.
    # The toe ε_toe = −b/E, where the line meets σ = 0, moves by the deflection of the zero reference's stress.
    if _num(a.get("toe_strain")) is not None:
        out["toe_strain_u"] = _u(of_strain(-reference_stress_pa * jc), inp)
    for strain_name, stress_name in (("ultimate_strain", "ultimate_stress_pa"), ("strain_at_break", "stress_at_break_pa"),
                                     ("yield_strain", "yield_stress_pa")):
        s = _num(a.get(stress_name))
        if _num(a.get(strain_name)) is not None and s is not None:
            out[f"{strain_name}_u"] = _u(of_strain((s - reference_stress_pa) * jc), inp)
    w, sb = _num(a.get("toughness_j_per_m3")), _num(a.get("stress_at_break_pa"))
    if w is not None and sb is not None:
        # W = ∫σ dε: scales as a stress; the deflection strain dε_δ = J_c dσ takes J_c (σ_b² − σ_0²)/2 off it.
        out["toughness_u_j_per_m3"] = _u(Sensitivity(force=w, diameter=-2.0 * w,
                                                     deflection=-0.5 * jc * (sb * sb - reference_stress_pa ** 2)), inp)
    return out


def _creep(a: dict[str, object], inp: UncertaintyInputs, jc: float) -> dict[str, object]:
    out: dict[str, object] = {}
    sigma = _num(a.get("stress_pa"))
    if sigma is not None:
        out["stress_u_pa"] = _u(of_stress(sigma), inp)
        out["strain_at_hold_end_u"] = _u(of_strain(sigma * jc), inp)
    at = a.get("compliance_at")
    if isinstance(at, dict):
        out["compliance_u_at"] = {k: _u(of_compliance(float(v), jc), inp) for k, v in at.items() if _num(v) is not None}
    j0 = _num(a.get("instantaneous_compliance_per_pa"))
    if j0 is not None:
        out["instantaneous_compliance_u_per_pa"] = _u(of_compliance(j0, jc), inp)
    # J_true(t) = J(t)(1 − e_F + 2e_d) − J_c e_δ: the offset falls on J0 alone, the retarded and flow terms
    # scale, and the retardation times do not change.
    for model in ("sls", "burgers", "prony"):
        fit = a.get(model)
        if not isinstance(fit, dict) or not isinstance(fit.get("parameters"), dict):
            continue
        pu: dict[str, float | None] = {}
        for name, v in fit["parameters"].items():
            val = _num(v)
            if val is None:
                pu[name] = None
            elif name == "e1_pa" or name == "e0_pa":
                pu[name] = _u(of_modulus(val, jc), inp)
            elif name.startswith("j") and name.endswith("_per_pa"):
                pu[name] = _u(of_compliance(val, jc if name == "j0_per_pa" else 0.0), inp)
            elif name.startswith("tau"):
                pu[name] = 0.0
            else:  # E2, η1, η2, the flow viscosity: scale as a stress
                pu[name] = _u(of_scale(val), inp)
        out[f"{model}_parameters_u"] = pu
    return out


def _dma_point(p: dict[str, object], inp: UncertaintyInputs, jc: float) -> dict[str, object]:
    e1, e2 = _num(p.get("storage_modulus_pa")), _num(p.get("loss_modulus_pa"))
    if e1 is None or e2 is None:
        return {}
    d1, d2, dabs, dtan = of_complex_modulus(e1, e2, jc)
    out: dict[str, object] = {"storage_modulus_u_pa": _u(d1, inp), "loss_modulus_u_pa": _u(d2, inp),
                              "modulus_abs_u_pa": _u(dabs, inp), "tan_delta_u": _u(dtan, inp)}
    j1, j2 = _num(p.get("storage_compliance_per_pa")), _num(p.get("loss_compliance_per_pa"))
    if j1 is not None:
        out["storage_compliance_u_per_pa"] = _u(of_compliance(j1, jc), inp)
    if j2 is not None:
        out["loss_compliance_u_per_pa"] = _u(of_compliance(j2, 0.0), inp)
    for name in ("stress_mean_pa", "stress_amplitude_pa", "loss_per_cycle_j_per_m3"):
        v = _num(p.get(name))
        if v is not None:
            unit = name.split("_", 2)[2] if name.startswith("stress") else "j_per_m3"
            stem = name[: -len(unit) - 1]
            out[f"{stem}_u_{unit}"] = _u(of_scale(v), inp)
    sa, phase = _num(p.get("stress_amplitude_pa")), _num(p.get("phase_rad"))
    if sa is not None and phase is not None and _num(p.get("strain_amplitude")) is not None:
        # |ε̂ − e_δ J_c σ̂| = ε_a − e_δ J_c σ_a cos δ to first order.
        out["strain_amplitude_u"] = _u(of_strain(jc * sa * math.cos(phase)), inp)
    return out


def propagate(kind: str, a: dict[str, object], inputs: UncertaintyInputs,
              reference_stress_pa: float = 0.0) -> dict[str, object]:
    """The `*_u` figures of an analysis document (SI, named as the figure with `_u` before its unit).

    `reference_stress_pa` is the stress at the strain's zero reference (a ramp's first sample).
    """
    jc = cantilever_compliance_per_pa(a)
    out: dict[str, object] = {"inputs": inputs.as_dict(), "force_rel": inputs.force_rel,
                              "cantilever_compliance_per_pa": jc}
    if kind == "step":
        out.update(_step(a, inputs, jc))
    elif kind == "ramp":
        out.update(_ramp(a, inputs, jc, reference_stress_pa))
    elif kind == "creep":
        out.update(_creep(a, inputs, jc))
    elif kind == "dma":
        points = a.get("points")
        out["points"] = [_dma_point(p, inputs, jc) for p in points] if isinstance(points, list) else []
    return out
