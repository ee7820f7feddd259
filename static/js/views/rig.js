// Rig: the backend, its state and limits, the calibration in use with its uncertainties, the records of this
// rig, and the per-mount step of a fresh deflection sensitivity (InvOLS) from a contact ramp against a rigid stop.

import { api } from "../api.js";
import { el, fmt, table } from "../ui.js";

const NM_PER_M = 1e9;
const UN_PER_N = 1e6;
const PCT = 100;

/** Parse a contact ramp CSV: two numeric columns x_p_m,volts (a header line and # comments are skipped). */
export function parseRamp(text) {
  const x = [];
  const v = [];
  for (const [i, raw] of text.split(/\r?\n/).entries()) {
    const line = raw.trim();
    if (!line || line.startsWith("#")) continue;
    const cells = line.split(/[,;\t ]+/);
    if (cells.length < 2) throw new Error(`line ${i + 1}: expected two columns x_p_m,volts`);
    const a = Number(cells[0]);
    const b = Number(cells[1]);
    if (!Number.isFinite(a) || !Number.isFinite(b)) {
      if (x.length === 0) continue; // the header
      throw new Error(`line ${i + 1}: not two numbers: ${line}`);
    }
    x.push(a);
    v.push(b);
  }
  if (!x.length) throw new Error("no samples in the file");
  return { x_p_m: x, volts: v };
}

function pct(u) {
  return u === null || u === undefined ? "not stated" : `± ${fmt(u * PCT, "%", 2)}`;
}

function calibrationRows(c) {
  const r = c.record;
  const rows = [
    ["record", `#${c.id}, calibrated ${r.calibrated_on}${c.selected ? " (in use)" : ""}`],
    ["K_c", `${fmt(c.kc_n_per_m, "N/m")} ${pct(c.kc_relative_uncertainty)} (${r.kc_method})`],
  ];
  if (c.kc_effective_n_per_m !== c.kc_n_per_m) rows.push(["K_eff (load position)", fmt(c.kc_effective_n_per_m, "N/m")]);
  rows.push(["InvOLS", c.invols_m_per_v === null ? "none (force sensitivity given directly)"
    : `${fmt(c.invols_m_per_v * NM_PER_M, "nm/V")}, measured ${r.invols_measured_on || "–"} (${r.invols_method || "–"})`]);
  rows.push(["force sensitivity", `${fmt(c.force_sensitivity_n_per_v * UN_PER_N, "µN/V")} ${pct(c.force_relative_uncertainty)}`]);
  return rows;
}

export function rigView() {
  const rigBox = el("div", { id: "rig-info" });
  const calBox = el("div", { id: "rig-calibration" });
  const records = el("tbody", { id: "rig-records" });
  const err = el("div", { class: "form-error", role: "alert", id: "rig-error" });
  const file = el("input", { type: "file", id: "invols-file", accept: ".csv,.txt,text/csv", "aria-label": "contact ramp CSV" });
  const fitBtn = el("button", { type: "button", class: "primary", id: "invols-fit", text: "Fit and use" });
  const result = el("div", { id: "invols-result", role: "status" });
  const invErr = el("div", { class: "form-error", role: "alert", id: "invols-error" });
  let inUse = null;

  async function load() {
    err.textContent = "";
    try {
      const state = await api("/api/rig");
      const rig = state.rig;
      const lim = rig.limits || {};
      rigBox.replaceChildren(table([
        ["rig", `${rig.name || "–"} (${rig.backend})`],
        ["state", rig.state],
        ["travel", `${fmt(lim.x_min_um, "µm")} … ${fmt(lim.x_max_um, "µm")}`],
        ["force limit", fmt(lim.force_max_uN, "µN")],
        ["loop period", fmt(rig.period_s * 1e3, "ms")],
      ]));
      const recs = await api(`/api/calibrations?rig_name=${encodeURIComponent(rig.name || "")}`);
      inUse = recs.find((c) => c.selected) || null;
      calBox.replaceChildren(inUse ? table(calibrationRows(inUse))
        : el("p", { class: "muted", text: rig.backend === "sim" ? "No record selected: the twin reports its own K_c." : "No record selected for this rig." }));
      fitBtn.disabled = !inUse;
      records.replaceChildren(...recs.map((c) => el("tr", { "data-calibration-id": c.id, class: c.selected ? "selected" : "" },
        el("td", { text: `#${c.id}` }),
        el("td", { text: c.record.calibrated_on }),
        el("td", { class: "num", text: fmt(c.kc_n_per_m, "N/m") }),
        el("td", { class: "num", text: c.invols_m_per_v === null ? "–" : fmt(c.invols_m_per_v * NM_PER_M, "nm/V") }),
        el("td", { text: c.selected ? "in use" : "" }))));
    } catch (e) {
      err.textContent = e.message;
    }
  }

  async function fit() {
    invErr.textContent = "";
    result.replaceChildren();
    if (!inUse) return;
    const f = file.files && file.files[0];
    if (!f) {
      invErr.textContent = "Choose the contact ramp's CSV first (columns x_p_m,volts).";
      return;
    }
    let ramp;
    try {
      ramp = parseRamp(await f.text());
    } catch (e) {
      invErr.textContent = `${f.name}: ${e.message}`;
      return;
    }
    fitBtn.disabled = true;
    try {
      const r = await api(`/api/calibrations/${inUse.id}/invols`, { method: "POST", body: { ...ramp, select: true } });
      result.replaceChildren(table([
        ["InvOLS", `${fmt(r.invols_m_per_v * NM_PER_M, "nm/V")} ± ${fmt(r.invols_uncertainty_m_per_v * NM_PER_M, "nm/V", 2)}`],
        ["change", `${r.invols_change_pct >= 0 ? "+" : ""}${fmt(r.invols_change_pct, "%", 3)} against ${fmt(r.previous_invols_m_per_v * NM_PER_M, "nm/V")} (${r.previous_invols_source})`],
        ["force sensitivity", `${fmt(r.force_sensitivity_n_per_v * UN_PER_N, "µN/V")} (was ${fmt(r.previous_force_sensitivity_n_per_v * UN_PER_N, "µN/V")})`],
        ["fit", `R² ${fmt(r.r_squared, "", 6)}, ${r.contact_points} of ${r.total_points} points in contact`],
        ["new record", `#${r.calibration.id}, in use from the next run`],
      ]));
      await load();
    } catch (e) {
      invErr.textContent = e.message;
    } finally {
      fitBtn.disabled = !inUse;
    }
  }

  fitBtn.addEventListener("click", fit);
  const root = el("div", { class: "page rig-page" },
    el("section", { class: "card" }, el("h2", { text: "Rig" }), rigBox, err),
    el("section", { class: "card" }, el("h2", { text: "Calibration in use" }), calBox),
    el("section", { class: "card", id: "invols-step" },
      el("h2", { text: "Fresh InvOLS for this mount" }),
      el("ol", {},
        el("li", { text: "Bring the cantilever onto a rigid stop (a clean glass slide), away from the fibril." }),
        el("li", { text: "Record a contact ramp: the closed-loop piezo position [m] and the force sensor's output [V], from the free lever into contact, as a CSV x_p_m,volts." }),
        el("li", { text: "Fit it here: the console finds the contact point, fits the contact slope, and stores a new record with this InvOLS (K_c and the rest unchanged), in use from the next run." })),
      el("div", { class: "actions" }, file, fitBtn), result, invErr),
    el("section", { class: "card" }, el("h2", { text: "Records of this rig" }),
      el("table", { class: "data" }, el("thead", {}, el("tr", {}, ...["record", "calibrated", "K_c", "InvOLS", ""].map((h) => el("th", { text: h })))), records)),
  );
  return { root, mounted: load };
}
