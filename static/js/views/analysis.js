// The analysis of a stored run on its page: creep J(t) with its fits, DMA moduli and loops, step
// metrics and strain response, a ramp's stress–strain with its E fit, yield, strength and break;
// tables in display units; "Re-analyse" redoes it on the server.

import { api } from "../api.js";
import { elongationUm, fitCompliance, fittedLoop, logspace, windowRange } from "../analysis.js";
import { COLORS, timeChart } from "../charts.js";
import { logXChart, loopChart, mergeOnX, stressStrainChart } from "../plots.js";
import { el, fmt, fmtTime } from "../ui.js";

const MPA = 1e-6;
const FIT_STYLE = {
  sls: { label: "SLS fit", color: "#2b8a3e", dash: [] },
  burgers: { label: "Burgers fit", color: "#c2255c", dash: [8, 4] },
  prony: { label: "Prony fit", color: "#e67700", dash: [2, 3] },
};
const LOOP_COLORS = ["#1971c2", "#d9480f", "#2b8a3e", "#7048e8", "#c2255c", "#e67700", "#0c8599", "#5c940d"];

/** Scale a value given in SI to display units (null stays null). */
function sc(v, k) {
  return v === null || v === undefined ? null : v * k;
}

/** "v ± u unit" in display units (k: SI → display) when the analysis gives the figure's standard uncertainty u
 * (`analysis.uncertainty`, docs/analysis.md "Uncertainty"); "v unit" without one. */
function pm(v, u, k, unit, sig = 4) {
  if (typeof u !== "number" || !(u > 0) || v === null || v === undefined) return fmt(sc(v, k), unit, sig);
  return `${fmt(sc(v, k), "", sig)} ± ${fmt(sc(u, k), unit, 2)}`;
}

/** The analysis's uncertainty document ({} for one stored before it had any). */
function unc(a) {
  return a.uncertainty || {};
}

/** A table with a header row; rows are arrays of cells (text, or [text, key] to tag the cell). */
function grid(id, head, rows) {
  return el("table", { class: "list analysis-table", id },
    el("thead", {}, el("tr", {}, ...head.map((h) => el("th", { text: h })))),
    el("tbody", {}, ...rows.map((r) => el("tr", {}, ...r.map((c) => {
      const [text, key] = Array.isArray(c) ? c : [c, null];
      return el("td", { text, "data-key": key, class: key ? "num" : null });
    })))));
}

/** A two-column table of [label, value, key] rows; `key` tags the value cell for scripts and tests. */
function kv(id, rows) {
  return el("table", { class: "kv", id }, el("tbody", {}, ...rows.filter(Boolean).map(([k, v, key]) =>
    el("tr", {}, el("th", { text: k }), el("td", { text: v, "data-key": key || null })))));
}

function box(id, cls = "chart-box") {
  return el("div", { class: cls, id });
}

function kcOf(run, a) {
  const cal = (run.rig || {}).calibration_in_use || {};
  return cal.kc_n_per_m || (run.rig || {}).kc_n_per_m || a.kc_n_per_m;
}

// -- creep ------------------------------------------------------------------------------------

function creepFitRows(a) {
  const rows = [];
  const gpas = (v) => fmt(sc(v, 1e-9), "GPa·s");
  const perMpa = (v) => fmt(sc(v, 1e6), "1/MPa");
  for (const model of ["sls", "burgers", "prony"]) {
    const fit = a[model];
    if (!fit) continue;
    const p = fit.parameters;
    const pu = unc(a)[`${model}_parameters_u`] || {};
    const mpa = (name) => pm(p[name], pu[name], MPA, "MPa");
    let params;
    if (model === "sls") params = `E1 ${mpa("e1_pa")} · E2 ${mpa("e2_pa")} · τ ${fmt(p.tau_s, "s")} · η2 ${gpas(p.eta2_pa_s)}`;
    else if (model === "burgers") {
      params = `E1 ${mpa("e1_pa")} · η1 ${gpas(p.eta1_pa_s)} · E2 ${mpa("e2_pa")} · τ2 ${fmt(p.tau2_s, "s")} · η2 ${gpas(p.eta2_pa_s)}`;
    } else {
      const units = fit.tau_s.map((tau, i) => `J_i at τ = ${fmt(tau, "s")} ${perMpa(fit.compliance_per_pa[i])}`);
      params = [`J0 ${perMpa(fit.j0_per_pa)}`, ...units, `η ${gpas(fit.flow_viscosity_pa_s)}`].join(" · ");
    }
    rows.push([FIT_STYLE[model].label.replace(" fit", ""), params, [fmt(fit.r2, "", 5), `${model}_r2`],
      [fmt(sc(fit.rmse_per_pa, 1e6), "1/MPa", 3), `${model}_rmse`], [String(fit.n_points), `${model}_n`]]);
  }
  return rows;
}

function creepSection(run, a, charts) {
  const t = a.resampled_t_s || [];
  const j = (a.resampled_compliance_per_pa || []).map((v) => v * 1e6);
  const chartBox = box("analysis-creep-chart", "chart-box analysis-chart wide");
  const parts = [{ x: t, y: j }];
  const series = [{ label: "J(t), log-bin means", unit: "1/MPa", color: COLORS.strain, points: true }];
  if (t.length > 1) {
    const grid_t = logspace(t[0], t[t.length - 1], 200);
    for (const model of ["sls", "burgers", "prony"]) {
      const fit = a[model];
      if (!fit) continue;
      parts.push({ x: grid_t, y: fitCompliance(model, fit, grid_t).map((v) => v * 1e6) });
      series.push({ label: FIT_STYLE[model].label, unit: "1/MPa", color: FIT_STYLE[model].color, dash: FIT_STYLE[model].dash });
    }
  }
  const u = unc(a);
  const compliance = Object.entries(a.compliance_at || {}).map(([ts, v]) =>
    [`J(${ts} s)`, pm(v, (u.compliance_u_at || {})[ts], 1e6, "1/MPa"), `compliance_${ts}s`]);
  const rec = a.recovery;
  const summary = kv("analysis-creep-summary", [
    ["hold force (mean ± sd)", `${fmt(sc(a.hold_force_mean_n, 1e6), "")} ± ${fmt(sc(a.hold_force_std_n, 1e6), "µN", 2)}`, "hold_force"],
    ["stress σ0 (above the preload)", pm(a.stress_pa, u.stress_u_pa, MPA, "MPa"), "stress"],
    ["hold", fmt(a.hold_s, "s"), "hold_s"],
    ["J0 (instantaneous)", pm(a.instantaneous_compliance_per_pa, u.instantaneous_compliance_u_per_pa, 1e6, "1/MPa"), "j0"],
    ...compliance,
    ["creep rate (last part of the hold)", `${fmt(sc(a.creep_rate_per_s, 6000), "%/min")} (${fmt(a.creep_rate_window_s[0], "")}–${fmt(a.creep_rate_window_s[1], "s")})`, "creep_rate"],
    ["creep strain at hold end (above the preload)", pm(a.strain_at_hold_end, u.strain_at_hold_end_u, 100, "%"), "strain_hold_end"],
    rec ? ["recovered strain", `${fmt(sc(rec.recovered_strain, 100), "%")} (${fmt(sc(rec.recovered_fraction, 100), "%", 3)} of the strain at hold end) in ${fmt(rec.recovery_s, "s")}`, "recovered"] : null,
    rec ? ["permanent strain", fmt(sc(rec.permanent_strain, 100), "%"), "permanent"] : null,
    ["time origin (load midpoint)", fmt(a.time_origin_s, "s"), "t0"],
    ["fitted from", fmt(a.fit_from_s, "s after the origin"), "fit_from"],
  ]);
  const fits = grid("analysis-fits", ["model", "parameters", "R²", "RMSE", "points"], creepFitRows(a));
  const root = el("div", { class: "analysis-body" },
    el("div", { class: "analysis-charts" }, chartBox),
    el("div", { class: "result-tables" },
      el("div", {}, el("h4", { text: "Creep compliance" }), summary),
      el("div", { class: "grow" }, el("h4", { text: "Fits on the log-resampled J(t)" }), fits)));
  return {
    root,
    draw() {
      const c = logXChart(chartBox, { title: a.preload ? "Creep compliance J(t) of the force increment (the preload's creep subtracted)" : "Creep compliance J(t) = ε(t)/σ0", xLabel: "t since the load midpoint [s]", yLabel: "J [1/MPa]", series });
      c.setData(mergeOnX(parts));
      charts.push(c);
    },
  };
}

// -- DMA --------------------------------------------------------------------------------------

function dmaRows(points, uPoints = []) {
  return points.map((p, i) => [uPoints[i] || {}, p]).map(([u, p]) => [
    [fmt(p.frequency_hz, "Hz"), "frequency"],
    [pm(p.storage_modulus_pa, u.storage_modulus_u_pa, MPA, "MPa"), "storage"],
    [pm(p.loss_modulus_pa, u.loss_modulus_u_pa, MPA, "MPa"), "loss"],
    [pm(p.tan_delta, u.tan_delta_u, 1, ""), "tan_delta"],
    [pm(p.modulus_abs_pa, u.modulus_abs_u_pa, MPA, "MPa"), "abs"],
    [fmt((p.phase_rad * 180) / Math.PI, "°", 3), "phase"],
    [`${fmt(sc(p.stress_mean_pa, MPA), "")} ± ${fmt(sc(p.stress_amplitude_pa, MPA), "MPa")}`, "stress"],
    [fmt(sc(p.strain_amplitude, 100), "%"), "strain_amplitude"],
    [`${fmt(sc(p.force_amplitude_n, 1e6), "µN")} / ${fmt(sc(p.elongation_amplitude_m, 1e6), "µm")}`, "amplitudes"],
    [`${fmt(sc(p.force_harmonic2_ratio, 100), "", 2)} / ${fmt(sc(p.elongation_harmonic2_ratio, 100), "%", 2)}`, "harmonic2"],
    [`${fmt(sc(p.loss_per_cycle_j_per_m3, 1e-3), "")} / ${fmt(sc(p.loop_area_j_per_m3, 1e-3), "kJ/m³")}`, "loss_per_cycle"],
    [`${p.cycles_analysed} of ${p.cycles_total}`, "cycles"],
    [`${fmt(p.window_start_s, "")}–${fmt(p.window_end_s, "s")}`, "window"],
  ]);
}

function dmaSection(run, a, data, charts) {
  const points = [...(a.points || [])].sort((p, q) => p.frequency_hz - q.frequency_hz);
  const moduliBox = box("analysis-dma-moduli", "chart-box analysis-chart");
  const tanBox = box("analysis-dma-tan", "chart-box analysis-chart");
  const loopBoxes = (a.points || []).map((p, i) => box(`analysis-loop-${i}`, "chart-box loop-chart"));
  const table = grid("analysis-dma-table",
    ["f", "E′", "E″", "tan δ", "|E*|", "δ", "σ mean ± ampl.", "ε ampl.", "F̂ / X̂", "2nd harm. F / X",
      "W / loop area", "cycles", "fitted"], dmaRows(points, unc(a).points || []));
  const kc = kcOf(run, a);
  const root = el("div", { class: "analysis-body" },
    el("div", { class: "analysis-charts" }, moduliBox, tanBox),
    el("div", { class: "table-scroll" }, table),
    el("h4", { text: `Force–elongation loops of the fitted cycles (elongation X = x_p − F/Kc, Kc ${fmt(kc, "N/m")}; dashed: the fitted sines)` }),
    el("div", { class: "loop-charts", id: "analysis-loops" }, ...loopBoxes));
  return {
    root,
    draw() {
      const f = points.map((p) => p.frequency_hz);
      const m = logXChart(moduliBox, {
        title: "Storage and loss modulus", xLabel: "f [Hz]", yLabel: "E′ [MPa]", y2Label: "E″ [MPa]",
        series: [
          { label: "E′", unit: "MPa", color: COLORS.force, width: 2, markers: true },
          { label: "E″", unit: "MPa", color: COLORS.strain, width: 2, dash: [6, 4], scale: "y2", markers: true },
        ],
      });
      m.setData([f, points.map((p) => sc(p.storage_modulus_pa, MPA)), points.map((p) => sc(p.loss_modulus_pa, MPA))]);
      const tan = logXChart(tanBox, {
        title: "Loss tangent", xLabel: "f [Hz]", yLabel: "tan δ", series: [{ label: "tan δ", color: COLORS.loop, width: 2, markers: true }],
      });
      tan.setData([f, points.map((p) => p.tan_delta)]);
      charts.push(m, tan);
      if (!data) return;
      const d = data.data;
      const x = elongationUm(d.x_p_um, d.f_uN, kc);
      const x0 = x[0];
      (a.points || []).forEach((p, i) => {
        const [i0, i1] = windowRange(d.t_s, p.window_start_s, p.window_end_s);
        const color = LOOP_COLORS[i % LOOP_COLORS.length];
        const c = loopChart(loopBoxes[i], {
          title: `${fmt(p.frequency_hz, "Hz")}: ${p.cycles_analysed} cycles`, xLabel: "X [µm]", yLabel: "F [µN]",
          series: [{ label: "measured", color }, { label: "fit", color: "#1d2330", dash: [5, 4], width: 1.5 }],
        });
        c.setData([null, [x.slice(i0, i1).map((v) => v - x0), d.f_uN.slice(i0, i1)], fittedLoop(p, a.area_m2, a.length_m)]);
        loopBoxes[i].dataset.points = String(i1 - i0);
        charts.push(c);
      });
    },
  };
}

// -- step -------------------------------------------------------------------------------------

function stepSection(run, a, data, charts) {
  const m = a.metrics || {};
  const ms = (v) => fmt(sc(v, 1e3), "ms");
  const un = (v) => fmt(sc(v, 1e6), "µN");
  // Overshoot and settling of the raw force against the command first; the paper's figures on the
  // moving average (relative to the response's final value) after, labelled with its window. An
  // analysis stored before version 2 has only the latter, under the plain names.
  const legacy = m.smoothed === undefined;
  const sm = legacy
    ? { window_s: null, overshoot_n: m.overshoot_n, overshoot_pct: m.overshoot_pct,
        settling_time_2pct_s: m.settling_time_2pct_s, settling_time_5pct_s: m.settling_time_5pct_s }
    : m.smoothed;
  const pct = (n, p) => (n === null || n === undefined ? "–" : `${un(n)} (${fmt(p, "%", 3)})`);
  const band = typeof m.settling_band_n === "number" ? m.settling_band_n : null;
  const win = typeof sm.window_s === "number" ? `${fmt(sm.window_s * 1e3, "ms", 3)} avg` : "moving avg";
  const metrics = kv("analysis-step-metrics", [
    ["force step ΔF", un(m.step_n), "step"],
    ["force before / after", `${fmt(sc(m.y_init_n, 1e6), "")} / ${un(m.y_final_n)}`, "levels"],
    ["overshoot (raw, vs command)", legacy ? "–" : pct(m.overshoot_n, m.overshoot_pct), "overshoot"],
    ["rise time (10–90 %)", ms(m.rise_time_s), "rise"],
    ["time to 90 %", ms(m.time_to_90pct_s), "t90"],
    [band === null ? "settling" : `settling (band ± ${fmt(band * 1e9, "nN", 3)})`,
      band === null ? "–" : (m.settling_time_s === null ? "never" : ms(m.settling_time_s)), "settling"],
    ["force noise σ (before the step)", fmt(sc(m.noise_std_n, 1e9), "nN", 3), "noise"],
    [`overshoot (smoothed, ${win})`, pct(sm.overshoot_n, sm.overshoot_pct), "overshoot_smoothed"],
    [`settling 2 % / 5 % (smoothed, ${win})`, `${fmt(sc(sm.settling_time_2pct_s, 1e3), "")} / ${ms(sm.settling_time_5pct_s)}`, "settling_smoothed"],
    ["steady-state error", fmt(sc(m.steady_state_error_n, 1e9), "nN"), "ess"],
    ["mean |error| transient / steady", m.transient ? `${fmt(sc(m.transient.mean_abs_error_n, 1e9), "")} / ${fmt(sc(m.steady.mean_abs_error_n, 1e9), "nN")}` : "–", "window_errors"],
    ["IAE", fmt(sc(m.iae_n_s, 1e6), "µN·s"), "iae"],
  ]);
  const strain = kv("analysis-step-strain-table", [
    ["stress step Δσ", pm(a.stress_step_pa, unc(a).stress_step_u_pa, MPA, "MPa"), "stress_step"],
    ["strain before / after", `${fmt(sc(a.strain_init, 100), "")} / ${fmt(sc(a.strain_final, 100), "%")}`, "strain_levels"],
    ["strain step Δε", pm(a.strain_step, unc(a).strain_step_u, 100, "%"), "strain_step"],
    ["secant modulus Δσ/Δε", pm(a.secant_modulus_pa, unc(a).secant_modulus_u_pa, MPA, "MPa"), "secant"],
    ["strain: time to 90 % of Δε", ms(a.strain_time_to_90pct_s), "strain_t90"],
    ["strain rate at the end", fmt(sc(a.strain_rate_end_per_s, 6000), "%/min"), "strain_rate"],
  ]);
  const chartBox = box("analysis-step-strain", "chart-box analysis-chart wide");
  const root = el("div", { class: "analysis-body" },
    el("div", { class: "result-tables" },
      el("div", {}, el("h4", { text: `Force step at ${fmt(a.step_at_s, "s")}` }), metrics),
      el("div", {}, el("h4", { text: "Strain response" }), strain)),
    el("div", { class: "analysis-charts" }, chartBox));
  return {
    root,
    draw() {
      if (!data) return;
      const d = data.data;
      const x = elongationUm(d.x_p_um, d.f_uN, kcOf(run, a));
      const l0Um = a.length_m * 1e6;
      // Zero at the programme's first tick, as the analysis (the gentle start's approach, t < 0, comes before it).
      const i0 = Math.max(0, d.t_s.findIndex((t) => t >= 0));
      const eps = x.map((v) => ((v - x[i0]) / l0Um) * 100);
      const c = timeChart(chartBox, {
        title: "Strain response ε = (X − X₀)/L0, X = x_p − F/Kc", yLabel: "strain [%]", y2Label: "force [µN]",
        series: [
          { label: "ε", unit: "%", color: COLORS.strain, width: 1.5 },
          { label: "ε before", unit: "%", color: COLORS.cmd, dash: [6, 4] },
          { label: "ε after", unit: "%", color: COLORS.loop, dash: [6, 4] },
          { label: "f", unit: "µN", color: COLORS.force, scale: "y2", width: 1 },
        ],
      });
      c.setData([d.t_s, eps, d.t_s.map(() => a.strain_init * 100), d.t_s.map(() => a.strain_final * 100), d.f_uN]);
      charts.push(c);
    },
  };
}

// -- ramp (tensile) ---------------------------------------------------------------------------

const RAMP_MARKS = {
  yield: { label: "yield (0.2 % offset)", color: "#7048e8" },
  uts: { label: "ultimate strength", color: "#2b8a3e" },
  break: { label: "break", color: "#c92a2a" },
};

function rampSection(run, a, data, charts) {
  const mpa = (v) => fmt(sc(v, MPA), "MPa");
  const pct = (v) => fmt(sc(v, 100), "%");
  const r = a.rupture;
  const u = unc(a);
  const summary = kv("analysis-ramp-summary", [
    ["modulus E (steepest window)", pm(a.modulus_pa, u.modulus_u_pa, MPA, "MPa"), "modulus"],
    ["R² of the E fit", fmt(a.modulus_r2, "", 5), "modulus_r2"],
    ["E fitted over strain", `${fmt(sc(a.modulus_fit_strain[0], 100), "")}–${pct(a.modulus_fit_strain[1])} (${a.modulus_fit_points} ticks, width ${pct(a.fit_width_strain)})`, "fit_range"],
    ["toe region (to where the E line meets σ = 0)", `0–${pct(a.toe_strain)}`, "toe"],
    ["yield (0.2 % offset)", a.yield_stress_pa === null ? "none before the break" : `${pm(a.yield_stress_pa, u.yield_stress_u_pa, MPA, "MPa")} at ${pm(a.yield_strain, u.yield_strain_u, 100, "%")}`, "yield"],
    ["ultimate tensile strength", `${pm(a.ultimate_stress_pa, u.ultimate_stress_u_pa, MPA, "MPa")} at ${pm(a.ultimate_strain, u.ultimate_strain_u, 100, "%")}`, "uts"],
    ["strain at break (the rupture point's)", a.ruptured ? pm(a.strain_at_break, u.strain_at_break_u, 100, "%") : "no break", "strain_at_break"],
    ["toughness (∫σ dε to the break)", a.ruptured ? pm(a.toughness_j_per_m3, u.toughness_u_j_per_m3, 1e-6, "MJ/m³") : "–", "toughness"],
    r ? ["rupture force", fmt(sc(r.force_n, 1e6), "µN"), "rupture_force"] : null,
    r ? ["break / detected at", `tick ${r.break_seq} (${fmt(r.t_s, "s")}) / tick ${r.seq}`, "rupture_ticks"] : null,
  ]);
  const chartBox = box("analysis-ramp-stress-strain", "chart-box analysis-chart wide");
  const root = el("div", { class: "analysis-body" },
    el("div", { class: "analysis-charts" }, chartBox),
    el("div", { class: "result-tables" },
      el("div", {}, el("h4", { text: a.ruptured ? "Tensile test to rupture" : "Tensile test (no rupture)" }), summary)));
  return {
    root,
    draw() {
      if (!data) return;
      const d = data.data;
      // σ = F/A [MPa] and ε = (X − X₀)/L0 [%] with X = x_p − F/Kc, up to the break tick (app/analysis/tensile.py).
      const n = r ? Math.min(r.break_seq + 1, d.t_s.length) : d.t_s.length;
      const x = elongationUm(d.x_p_um.slice(0, n), d.f_uN.slice(0, n), kcOf(run, a));
      const l0Um = a.length_m * 1e6;
      // Zero at the programme's first tick, as the analysis (the gentle start's approach, t < 0, comes before it).
      const i0 = Math.max(0, d.t_s.findIndex((t) => t >= 0));
      const eps = x.map((v) => ((v - x[i0]) / l0Um) * 100);
      const sigma = d.f_uN.slice(0, n).map((f) => (f * 1e-12) / a.area_m2);
      const e = a.modulus_pa * MPA / 100; // MPa per % strain
      const b = a.modulus_intercept_pa * MPA;
      const toePct = a.toe_strain * 100;
      const fitTo = a.modulus_fit_strain[1] * 100;
      const series = [
        { label: "measured σ(ε)", color: COLORS.force, width: 1.25 },
        { label: `E fit ${fmt(a.modulus_pa * MPA, "MPa")}`, color: "#1d2330", dash: [6, 4], width: 2 },
      ];
      const parts = [[eps, sigma], [[toePct, fitTo], [0, e * fitTo + b]]];
      if (a.yield_stress_pa !== null) {
        const off = a.yield_offset_strain * 100;
        series.push({ label: "0.2 % offset line", color: RAMP_MARKS.yield.color, dash: [2, 3], width: 1 });
        parts.push([[toePct + off, a.yield_strain * 100], [0, e * (a.yield_strain * 100 - off) + b]]);
        series.push({ ...RAMP_MARKS.yield, marker: true });
        parts.push([[a.yield_strain * 100], [a.yield_stress_pa * MPA]]);
      }
      // The break as a ring under the strength's dot: on a force ramp the two are often the same tick.
      if (a.ruptured) {
        series.push({ ...RAMP_MARKS.break, marker: true, fill: "#fff", radius: 9 });
        parts.push([[a.strain_at_break * 100], [a.stress_at_break_pa * MPA]]);
      }
      series.push({ ...RAMP_MARKS.uts, marker: true, radius: 5 });
      parts.push([[a.ultimate_strain * 100], [a.ultimate_stress_pa * MPA]]);
      const c = stressStrainChart(chartBox, { title: "Stress–strain σ = F/A, ε = (X − X₀)/L0", xLabel: "strain [%]", yLabel: "stress [MPa]", series });
      c.setData([null, ...parts]);
      chartBox.dataset.series = series.map((s) => s.label).join("|");
      charts.push(c);
    },
  };
}

// -- stress relaxation ------------------------------------------------------------------------

/** E(t) of a Prony fit {e_inf_pa, times_s, moduli_pa} at times t [s], in MPa. */
function pronyModulusMpa(fit, t) {
  return t.map((tt) => (fit.e_inf_pa + fit.times_s.reduce((acc, lam, k) => acc + fit.moduli_pa[k] * Math.exp(-tt / lam), 0)) * MPA);
}

function relaxationSection(run, a, charts) {
  const mpa = (v) => fmt(sc(v, MPA), "MPa");
  const pct = (v) => fmt(sc(v, 100), "%");
  const levels = a.levels || [];
  const rows = levels.map((lv) => {
    const f = lv.prony;
    const terms = f ? f.times_s.map((lam, k) => `${mpa(f.moduli_pa[k])} at λ ${fmt(lam, "s")}`).join(" · ") : (lv.prony_error || "–");
    return [[String(lv.index), `level_${lv.index}`], [pct(lv.strain_held), `strain_${lv.index}`],
      [mpa((lv.modulus_at || {})["0.1"]), `e01_${lv.index}`], [mpa((lv.modulus_at || {})["1"]), `e1_${lv.index}`],
      [mpa((lv.modulus_at || {})["10"]), `e10_${lv.index}`], [mpa(lv.stress_peak_pa), `peak_${lv.index}`],
      [mpa(lv.stress_end_pa), `end_${lv.index}`], [fmt(sc(lv.relaxed_fraction, 100), "%", 3), `relaxed_${lv.index}`],
      [f ? String(f.n_terms) : "–", `prony_n_${lv.index}`], [f ? mpa(f.e_inf_pa) : "–", `prony_einf_${lv.index}`], terms,
      [f ? mpa(f.rms_pa) : "–", `prony_rms_${lv.index}`]];
  });
  const table = grid("analysis-relaxation-levels",
    ["level", "strain held", "E(0.1 s)", "E(1 s)", "E(10 s)", "σ peak", "σ end", "relaxed", "Prony N", "E∞", "Prony terms", "residual rms"], rows);
  const chartBox = box("analysis-relaxation-chart", "chart-box analysis-chart wide");
  const root = el("div", { class: "analysis-body" },
    el("div", { class: "analysis-charts" }, chartBox),
    el("div", { class: "result-tables" },
      el("div", { class: "grow" }, el("h4", { text: "Relaxation modulus E(t) per level (a later level: incremental), Prony fit E∞ + Σ E_k e^(−t/λ_k)" }), table)));
  return {
    root,
    draw() {
      const parts = [];
      const series = [];
      levels.forEach((lv, i) => {
        const f = lv.prony;
        if (!f || !f.residual_t_s.length) return;
        const color = LOOP_COLORS[i % LOOP_COLORS.length];
        const t = f.residual_t_s;
        const fitted = pronyModulusMpa(f, t);
        // the log-bin means the fit saw: the fit plus its residual
        parts.push({ x: t, y: fitted.map((v, k) => v + f.residual_pa[k] * MPA) });
        series.push({ label: `level ${lv.index}: E(t), log-bin means`, unit: "MPa", color, points: true });
        const g = logspace(t[0], t[t.length - 1], 200);
        parts.push({ x: g, y: pronyModulusMpa(f, g) });
        series.push({ label: `level ${lv.index}: Prony fit (N = ${f.n_terms})`, unit: "MPa", color, dash: [6, 4] });
      });
      if (!parts.length) return;
      const c = logXChart(chartBox, { title: "Relaxation modulus E(t) = Δσ(t)/Δε", xLabel: "t since the step's centroid [s]", yLabel: "E [MPa]", series });
      c.setData(mergeOnX(parts));
      charts.push(c);
    },
  };
}

// -- cyclic loading ---------------------------------------------------------------------------

function cyclicSection(run, a, data, charts) {
  const mpa = (v) => fmt(sc(v, MPA), "MPa");
  const pct = (v) => fmt(sc(v, 100), "%");
  const cycles = a.cycles || [];
  const rows = cycles.map((c) => [[String(c.index), `cycle_${c.index}`],
    [fmt(sc(c.loop_area_j_per_m3, 1e-6), "MJ/m³"), `loop_area_${c.index}`], [fmt(c.hysteresis, "", 3), `hysteresis_${c.index}`],
    [fmt(c.loss_coefficient, "", 3), `loss_${c.index}`], [mpa(c.peak_stress_pa), `peak_stress_${c.index}`],
    [pct(c.peak_strain), `peak_strain_${c.index}`], [c.set_strain === null ? "–" : pct(c.set_strain), `set_${c.index}`]]);
  const summary = kv("analysis-cyclic-summary", [
    ["mode", a.mode, "mode"],
    ["cycles", String(cycles.length), "cycles"],
    ["first / steady (last) loop area", fmt(a.first_to_steady_loop_area, "", 4), "first_to_steady_area"],
    ["first / steady peak stress", fmt(a.first_to_steady_peak_stress, "", 4), "first_to_steady_peak"],
    ["steady (within 5 % of the last loop) from cycle", a.steady_from_cycle === null ? "–" : String(a.steady_from_cycle), "steady_from"],
  ]);
  const table = grid("analysis-cyclic-cycles", ["cycle", "loop area", "hysteresis", "loss coefficient", "peak σ", "peak ε", "set strain"], rows);
  const chartBox = box("analysis-cyclic-loops", "chart-box analysis-chart wide");
  const root = el("div", { class: "analysis-body" },
    el("div", { class: "analysis-charts" }, chartBox),
    el("div", { class: "result-tables" },
      el("div", {}, el("h4", { text: "Cycles" }), summary),
      el("div", { class: "grow" }, el("h4", { text: "Per cycle (loop area: energy dissipated per volume)" }), table)));
  return {
    root,
    draw() {
      if (!data || !cycles.length) return;
      const d = data.data;
      // ε from the record's first tick (the analysis's zero is the baseline's mean: a shift of the loops, no change of their area)
      const x = elongationUm(d.x_p_um, d.f_uN, kcOf(run, a));
      const l0Um = a.length_m * 1e6;
      const f0 = a.mode === "strain" ? a.reference_force_n * 1e6 : 0;
      const series = [];
      const parts = [];
      cycles.slice(0, LOOP_COLORS.length).forEach((c, i) => {
        const idx = [];
        d.t_s.forEach((t, k) => { if (t >= c.start_s && t < c.end_s) idx.push(k); });
        parts.push([idx.map((k) => ((x[k] - x[0]) / l0Um) * 100), idx.map((k) => ((d.f_uN[k] - f0) * 1e-12) / a.area_m2)]);
        series.push({ label: `cycle ${c.index}`, color: LOOP_COLORS[i], width: 1.25 });
      });
      const ch = stressStrainChart(chartBox, { title: "Hysteresis loops σ(ε)", xLabel: "strain [%]", yLabel: "stress [MPa]", series });
      ch.setData([null, ...parts]);
      charts.push(ch);
    },
  };
}

// -- the panel --------------------------------------------------------------------------------

/** The analysis card of run `id`: show(run, data) draws it; the Re-analyse button redoes it. */
export function analysisPanel(id) {
  const charts = [];
  const title = el("h3", { text: "Analysis" });
  const note = el("span", { class: "muted", id: "analysis-note" });
  const btn = el("button", { type: "button", id: "reanalyse-btn", text: "Re-analyse", title: "redo the analysis from the stored ticks (POST /api/runs/{id}/analyze)" });
  const status = el("span", { class: "muted", id: "analysis-status", role: "status" });
  const body = el("div", { id: "analysis-body" });
  const root = el("section", { class: "card analysis", id: "analysis" },
    el("div", { class: "analysis-head" }, title, note, btn, status), body);
  let lastData = null;

  function clear() {
    for (const c of charts.splice(0)) c.destroy();
    body.replaceChildren();
  }

  function show(run, data) {
    lastData = data;
    clear();
    const a = (run.results || {}).analysis;
    const finished = !["pending", "running"].includes(run.status);
    btn.disabled = !finished;
    root.dataset.kind = run.kind;
    if (!a) {
      root.dataset.state = "none";
      note.textContent = "";
      body.append(el("p", { class: "muted", text: finished ? "No analysis is stored with this run. Re-analyse to compute it from the stored ticks." : "The run is analysed when it ends." }));
      return;
    }
    note.textContent = `version ${a.version}`;
    if (a.error) {
      root.dataset.state = "error";
      body.append(el("p", { class: "analysis-error", id: "analysis-error", role: "alert" },
        el("strong", { text: "No analysis: " }), a.error));
      return;
    }
    root.dataset.state = "ok";
    const warnings = a.warnings || [];
    if (warnings.length) body.append(el("ul", { class: "analysis-warnings", id: "analysis-warnings" }, ...warnings.map((w) => el("li", { text: w }))));
    const geometry = el("p", { class: "muted small", text: `d ${fmt(a.diameter_m * 1e9, "nm")} · L0 ${fmt(a.length_m * 1e6, "µm")} · A ${fmt(a.area_m2 * 1e12, "µm²")} · Kc ${fmt(a.kc_n_per_m, "N/m")}` });
    let section;
    if (run.kind === "creep") section = creepSection(run, a, charts);
    else if (run.kind === "dma") section = dmaSection(run, a, data, charts);
    else if (run.kind === "step") section = stepSection(run, a, data, charts);
    else if (run.kind === "ramp") section = rampSection(run, a, data, charts);
    else if (run.kind === "relaxation") section = relaxationSection(run, a, charts);
    else if (run.kind === "cyclic") section = cyclicSection(run, a, data, charts);
    else {
      body.append(el("p", { class: "muted", text: `No analysis view for ${run.kind} runs.` }));
      return;
    }
    body.append(geometry, section.root);
    section.draw();
  }

  async function reanalyse() {
    btn.disabled = true;
    status.textContent = "analysing…";
    try {
      const run = await api(`/api/runs/${id}/analyze`, { method: "POST" });
      show(run, lastData);
      status.textContent = `re-analysed ${fmtTime(new Date().toISOString())}`;
    } catch (e) {
      status.textContent = `Re-analyse failed: ${e.message}`;
      btn.disabled = false;
    }
  }

  btn.addEventListener("click", reanalyse);
  return {
    root,
    show,
    destroy: clear,
  };
}
