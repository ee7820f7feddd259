// "Nominal from sample": fills the controller form's nominal model from the selected sample's
// diameter and length (GET /api/samples/{id}/nominal, K_f = E·A/L0) with an editable modulus E.

import { api, cleanMsg } from "./api.js";
import { el, fmt } from "./ui.js";

export const DEFAULT_MODULUS_MPA = 300;
const FIELDS = ["kc_n_per_m", "kf_n_per_m", "df_ns_per_m", "mf_kg"];

/**
 * The helper row for the nominal fieldset of `form` (a SchemaForm of ControllerSettings);
 * `sample()` gives the selected sample ({id, diameter_nm, length_um, label}) or null.
 */
export function nominalHelper(form, sample) {
  const modulus = el("input", {
    type: "number", id: "nominal-modulus", min: 0, step: "any", value: DEFAULT_MODULUS_MPA, inputmode: "decimal",
    "aria-label": "Young's modulus E for the nominal model [MPa]",
    title: "modulus of the stiffest region the test reaches (E_lin for a test into the linear region)",
  });
  const btn = el("button", { type: "button", id: "nominal-from-sample", text: "Fill from sample" });
  const note = el("div", { class: "hint", id: "nominal-note", role: "status" });
  const error = el("div", { class: "field-error", id: "nominal-error", role: "alert" });

  async function fill() {
    error.textContent = "";
    note.textContent = "";
    const s = sample();
    if (!s) {
      error.textContent = "choose a sample first";
      return;
    }
    const e = Number(modulus.value);
    if (!(modulus.value.trim() && Number.isFinite(e) && e > 0)) {
      error.textContent = "enter a modulus above 0 MPa";
      return;
    }
    btn.disabled = true;
    try {
      const n = await api(`/api/samples/${s.id}/nominal?modulus_MPa=${encodeURIComponent(e)}`);
      // Six significant digits: as exact as the model is, and readable in the fields.
      form.setValue({ nominal: Object.fromEntries(FIELDS.map((k) => [k, +n[k].toPrecision(6)])) });
      for (const k of FIELDS) {
        const f = form.field(["nominal", k]);
        if (f) f.setError(null);
      }
      note.textContent = `K_f = E·A/L0 = ${fmt(n.kf_n_per_m, "N/m")} for ${s.label} (d ${fmt(s.diameter_nm, "nm")}, L0 ${fmt(s.length_um, "µm")}, E ${fmt(n.modulus_MPa, "MPa")}); ` +
        `D_f, M_f keep the paper's time constants; K_c ${fmt(n.kc_n_per_m, "N/m")} (${n.kc_source}).`;
    } catch (err) {
      error.textContent = err.fieldErrors && err.fieldErrors.length ? err.fieldErrors.map((d) => cleanMsg(d.msg)).join("; ") : err.message;
    } finally {
      btn.disabled = false;
    }
  }

  btn.addEventListener("click", fill);
  modulus.addEventListener("keydown", (ev) => {
    if (ev.key === "Enter") {
      ev.preventDefault();
      fill();
    }
  });
  return el("div", { class: "nominal-box" },
    el("div", { class: "nominal-helper" }, el("label", { for: "nominal-modulus", text: "From the sample at E" }), modulus,
      el("span", { class: "unit-after", text: "MPa" }), btn),
    note, error);
}
