// Small DOM and formatting helpers shared by the views.

/** Create an element: el("div", {class: "x", text: "…"}, child, …). */
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on") && typeof v === "function") e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? "" : v);
  }
  e.append(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
  return e;
}

/** A number with `sig` significant digits and its unit, or "–". */
export function fmt(v, unit = "", sig = 4) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  if (typeof v !== "number") return `${v}${unit ? ` ${unit}` : ""}`;
  let s;
  if (v === 0) s = "0";
  else if (Math.abs(v) >= 1e6 || Math.abs(v) < 1e-4) s = v.toExponential(sig - 1);
  else s = String(+v.toPrecision(sig));
  return unit ? `${s} ${unit}` : s;
}

export function fmtTime(iso) {
  if (!iso) return "–";
  const d = new Date(/[zZ]|[+-]\d\d:\d\d$/.test(iso) ? iso : `${iso}Z`);
  return d.toLocaleString(undefined, { dateStyle: "medium", timeStyle: "medium" });
}

export function banner(text, kind = "error") {
  const b = document.getElementById("banner");
  b.textContent = text || "";
  b.className = `banner ${kind}`;
  b.hidden = !text;
}

/** "0.07 µN (14 %)", or "–" when the figure does not exist (null). */
function withPct(uN, pct) {
  return uN === null || uN === undefined ? "–" : `${fmt(uN, "µN")} (${fmt(pct, "%", 3)})`;
}

/** A time in ms, "–" for a missing figure (null). */
function inMs(s) {
  return s === null || s === undefined ? "–" : fmt(s * 1e3, "ms");
}

/**
 * Headline results of a run (display units) as [label, text] rows. Step: overshoot and settling of
 * the raw force against the command first (settling in ± the band; "never" if still outside it at
 * the end), then the paper's figures on the moving average, labelled with its window.
 */
/** "v ± u unit" when the figure has a standard uncertainty u (same display unit), "v unit" without one. */
export function fmtPm(v, u, unit = "", sig = 4) {
  if (typeof u !== "number" || !(u > 0) || typeof v !== "number") return fmt(v, unit, sig);
  return `${fmt(v, "", sig)} ± ${fmt(u, unit, 2)}`;
}

export function keyResultRows(k) {
  const step = k.overshoot_uN !== undefined;
  const band = typeof k.settling_band_uN === "number" ? k.settling_band_uN : null;
  const win = typeof k.smoothed_window_ms === "number" ? `${fmt(k.smoothed_window_ms, "ms", 3)} avg` : "moving avg";
  const rows = [
    ["max force", fmt(k.max_force_uN, "µN")],
    ["max strain (from the run's first tick)", fmt(k.max_strain_pct, "%")],
    ["overshoot (raw, vs command)", step ? withPct(k.overshoot_uN, k.overshoot_pct) : undefined],
    ["rise time", k.rise_time_s !== undefined ? inMs(k.rise_time_s) : undefined],
    [band === null ? "settling" : `settling (band ± ${fmt(band * 1e3, "nN", 3)})`,
      k.settling_time_s !== undefined ? (k.settling_time_s === null && band !== null ? "never" : inMs(k.settling_time_s)) : undefined],
    ["steady-state error", k.steady_state_error_uN !== undefined ? fmt(k.steady_state_error_uN === null ? null : k.steady_state_error_uN * 1e3, "nN") : undefined],
    [`overshoot (smoothed, ${win})`, k.smoothed_overshoot_uN !== undefined ? withPct(k.smoothed_overshoot_uN, k.smoothed_overshoot_pct) : undefined],
    [`settling 2 % (smoothed, ${win})`, k.smoothed_settling_time_2pct_s !== undefined ? inMs(k.smoothed_settling_time_2pct_s) : undefined],
    ["creep strain at hold end (above the preload)", k.creep_strain_end_pct !== undefined ? fmtPm(k.creep_strain_end_pct, k.creep_strain_end_u_pct, "%") : undefined],
    ["mean hold force", k.hold_force_mean_uN !== undefined ? fmt(k.hold_force_mean_uN, "µN") : undefined],
    ["modulus E", k.modulus_MPa !== undefined ? `${fmtPm(k.modulus_MPa, k.modulus_u_MPa, "MPa")} (R² ${fmt(k.modulus_r2, "", 5)})` : undefined],
    ["yield (0.2 % offset)", k.yield_stress_MPa !== undefined ? (k.yield_stress_MPa === null ? "none" : `${fmtPm(k.yield_stress_MPa, k.yield_stress_u_MPa, "MPa")} at ${fmtPm(k.yield_strain_pct, k.yield_strain_u_pct, "%")}`) : undefined],
    ["ultimate tensile strength", k.ultimate_stress_MPa !== undefined ? fmtPm(k.ultimate_stress_MPa, k.ultimate_stress_u_MPa, "MPa") : undefined],
    ["strain at break", k.strain_at_break_pct !== undefined ? fmtPm(k.strain_at_break_pct, k.strain_at_break_u_pct, "%") : undefined],
    ["toughness", k.toughness_MJ_per_m3 !== undefined ? fmtPm(k.toughness_MJ_per_m3, k.toughness_u_MJ_per_m3, "MJ/m³") : undefined],
    ["rupture force", k.rupture_force_uN !== undefined ? fmt(k.rupture_force_uN, "µN") : undefined],
    // A ramp's strain at break is its rupture point's strain: shown once, as the strain at break.
    ["rupture strain", k.rupture_strain_pct !== undefined && k.strain_at_break_pct === undefined ? fmt(k.rupture_strain_pct, "%") : undefined],
  ];
  return rows.filter(([, v]) => v !== undefined && (k.max_force_uN !== undefined || v !== "–"));
}

/** Loop timing of a run (server figures in s) as [label, text] rows. */
export function timingRows(t) {
  if (!t || !t.ticks) return [];
  const us = (v) => fmt(v * 1e6, "µs", 3);
  return [
    ["lateness p50", us(t.lateness_p50_s)],
    ["lateness p99", us(t.lateness_p99_s)],
    ["lateness max", us(t.lateness_max_s)],
    ["ticks later than one period", String(t.ticks_late_over_period)],
    ["real-time priority", t.priority ? (t.priority.granted ? t.priority.detail : `no (${t.priority.detail})`) : "–"],
  ];
}

export function table(rows, cls = "kv") {
  return el("table", { class: cls }, el("tbody", {}, rows.map(([k, v]) => el("tr", {}, el("th", { text: k }), el("td", { text: v })))));
}

export const CONTROLLER_LABELS = { auto: "auto (robust)", fb: "FB only", "2dof": "2-DOF", "2dof-mec": "2-DOF + MEC", strain: "strain control" };
export const KIND_LABELS = { step: "Step", creep: "Creep", dma: "DMA (sinusoidal)", ramp: "Ramp", relaxation: "Stress relaxation", cyclic: "Cyclic" };

/** The badge of a run's end: its status, or "ruptured" for a run that completed because its fibril broke. */
export function runBadge(run, id = null) {
  const ruptured = run.status === "completed" && run.outcome === "ruptured";
  return el("span", {
    class: "badge", id, "data-state": ruptured ? "ruptured" : run.status, "data-status": run.status,
    text: ruptured ? "ruptured" : run.status, title: ruptured ? "completed: the fibril ruptured (the rupture detector stopped the run)" : null,
  });
}
