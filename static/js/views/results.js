// Results across samples: GET /api/results by kind and filters as a table, its CSV, and for DMA
// E′ vs frequency per sample. The filters live in the URL (#/results?kind=dma&species=…).

import { api, download } from "../api.js";
import { logXChart, mergeOnX } from "../plots.js";
import { CONTROLLER_LABELS, el, fmt, fmtPm, fmtTime } from "../ui.js";

const KINDS = { dma: "DMA", creep: "Creep", step: "Step", ramp: "Ramp" };
const STATUSES = { completed: "completed", aborted: "aborted", failed: "failed", interrupted: "interrupted", any: "any" };
const SAMPLE_COLORS = ["#d9480f", "#1971c2", "#2b8a3e", "#7048e8", "#c2255c", "#e67700", "#0c8599", "#5c940d", "#862e9c", "#495057"];
// Shown in their own columns first (run, sample) or not at all.
const HIDDEN = new Set(["run_id", "sample_id", "label", "analysis_version", "donor_age", "outcome"]);
const UNITS = [
  [/_MJ_per_m3$/, "MJ/m³"], [/_uN_per_s$/, "µN/s"], [/_per_MPa$/, "1/MPa"], [/_pct_per_min$/, "%/min"], [/_MPa$/, "MPa"], [/_uN$/, "µN"], [/_pct$/, "%"], [/_hz$/, "Hz"],
  [/_nm$/, "nm"], [/_um$/, "µm"], [/_s$/, "s"],
];

/** Column header of an API field: "storage_modulus_MPa" → "storage modulus [MPa]". */
export function header(key) {
  for (const [re, unit] of UNITS) {
    if (re.test(key)) return `${key.replace(re, "").replace(/_/g, " ")} [${unit}]`;
  }
  return key.replace(/_/g, " ");
}

/** The API's name of a figure's standard uncertainty: "modulus_MPa" → "modulus_u_MPa", "tan_delta" → "tan_delta_u". */
export function uncertaintyKey(key) {
  for (const [re] of UNITS) {
    const m = key.match(re);
    if (m) return `${key.slice(0, m.index)}_u${m[0]}`;
  }
  return `${key}_u`;
}

function cell(key, v) {
  if (key === "controller") return CONTROLLER_LABELS[v] || v || "–";
  if (key === "ended_at") return fmtTime(v);
  if (typeof v === "number") return fmt(v);
  return v === null || v === undefined || v === "" ? "–" : String(v);
}

export function resultsView(query = "") {
  const initial = new URLSearchParams(query);
  const f = {
    kind: el("select", { id: "results-kind", "aria-label": "kind" }, ...Object.entries(KINDS).map(([k, v]) => el("option", { value: k, text: v }))),
    species: el("input", { type: "text", id: "results-species", placeholder: "any", autocomplete: "off" }),
    tissue: el("input", { type: "text", id: "results-tissue", placeholder: "any", autocomplete: "off" }),
    label: el("input", { type: "search", id: "results-label", placeholder: "contains…", autocomplete: "off" }),
    diameter_min_nm: el("input", { type: "number", min: 0, step: "any", id: "results-dmin", placeholder: "≥" }),
    diameter_max_nm: el("input", { type: "number", min: 0, step: "any", id: "results-dmax", placeholder: "≤" }),
    controller: el("select", { id: "results-controller", "aria-label": "controller" },
      el("option", { value: "", text: "any" }), ...Object.entries(CONTROLLER_LABELS).map(([k, v]) => el("option", { value: k, text: v }))),
    status: el("select", { id: "results-status", "aria-label": "status" }, ...Object.entries(STATUSES).map(([k, v]) => el("option", { value: k, text: v }))),
  };
  const labels = { kind: "kind", species: "species", tissue: "tissue", label: "label", diameter_min_nm: "diameter ≥ [nm]", diameter_max_nm: "diameter ≤ [nm]", controller: "controller", status: "run status" };
  for (const [k, input] of Object.entries(f)) if (initial.has(k)) input.value = initial.get(k);
  if (!f.kind.value) f.kind.value = "dma";

  const count = el("span", { class: "muted", id: "results-count" });
  const err = el("div", { class: "form-error", role: "alert", id: "results-error" });
  const csv = el("a", { class: "button", id: "results-csv", text: "Download CSV" });
  const thead = el("thead");
  const tbody = el("tbody", { id: "results-body" });
  const plotBox = el("div", { class: "chart-box analysis-chart wide", id: "results-dma-chart" });
  const plotCard = el("section", { class: "card", id: "results-plot", hidden: true }, plotBox);
  let chart = null;
  let timer = 0;
  let seq = 0;

  function params(format) {
    const p = new URLSearchParams();
    for (const [k, input] of Object.entries(f)) if (input.value.trim()) p.set(k, input.value.trim());
    if (format) p.set("format", format);
    return p;
  }

  function drawDma(rows) {
    if (chart) chart.destroy();
    chart = null;
    plotCard.hidden = f.kind.value !== "dma" || rows.length === 0;
    if (plotCard.hidden) return;
    // One series per sample: E′ at each frequency, the mean over that sample's runs.
    const bySample = new Map();
    for (const r of rows) {
      if (r.storage_modulus_MPa === null || r.storage_modulus_MPa === undefined) continue;
      const s = bySample.get(r.sample_id) || { label: r.label, runs: new Set(), at: new Map() };
      s.runs.add(r.run_id);
      const a = s.at.get(r.frequency_hz) || [];
      a.push(r.storage_modulus_MPa);
      s.at.set(r.frequency_hz, a);
      bySample.set(r.sample_id, s);
    }
    const samples = [...bySample.values()];
    const parts = samples.map((s) => {
      const fs = [...s.at.keys()].sort((a, b) => a - b);
      return { x: fs, y: fs.map((fr) => s.at.get(fr).reduce((a, b) => a + b, 0) / s.at.get(fr).length) };
    });
    chart = logXChart(plotBox, {
      title: "Storage modulus E′ vs frequency, per sample (mean over its runs)", xLabel: "f [Hz]", yLabel: "E′ [MPa]",
      series: samples.map((s, i) => ({ label: `${s.label} (${s.runs.size} run${s.runs.size === 1 ? "" : "s"}) E′`, unit: "MPa", color: SAMPLE_COLORS[i % SAMPLE_COLORS.length], width: 2, markers: true })),
    });
    chart.setData(mergeOnX(parts));
    plotBox.dataset.series = String(samples.length);
  }

  function render(doc) {
    const rows = doc.rows;
    const keys = [];
    for (const r of rows) for (const k of Object.keys(r)) if (!HIDDEN.has(k) && !keys.includes(k)) keys.push(k);
    // A figure's uncertainty is shown with it ("v ± u"), not in a column of its own (the CSV keeps both).
    // A column whose uncertainties are all zero or missing (nothing stated for those runs) shows no "± u".
    const uKeys = new Set(keys.filter((k) => keys.includes(uncertaintyKey(k))).map(uncertaintyKey));
    const stated = (uk) => rows.some((r) => typeof r[uk] === "number" && r[uk] > 0);
    const uOf = new Map(keys.filter((k) => uKeys.has(uncertaintyKey(k)) && stated(uncertaintyKey(k))).map((k) => [k, uncertaintyKey(k)]));
    const shown = keys.filter((k) => !uKeys.has(k));
    const text = (r, k) => (uOf.has(k) && typeof r[k] === "number" ? fmtPm(r[k], r[uOf.get(k)]) : cell(k, r[k]));
    thead.replaceChildren(el("tr", {}, el("th", { text: "run" }), el("th", { text: "sample" }),
      ...shown.map((k) => el("th", { text: uOf.has(k) ? header(k).replace(" [", " ± u [") : header(k), title: k }))));
    tbody.replaceChildren(...(rows.length ? rows.map((r) => el("tr", { "data-run-id": r.run_id },
      el("td", {}, el("a", { href: `#/runs/${r.run_id}`, text: `run ${r.run_id}` })),
      el("td", {}, el("a", { href: `#/samples/${r.sample_id}`, text: r.label })),
      ...shown.map((k) => el("td", { text: text(r, k), "data-key": k, class: typeof r[k] === "number" ? "num" : null }))))
      : [el("tr", {}, el("td", { colspan: shown.length + 2, class: "muted", text: "no analysed runs match" }))]));
    const runs = new Set(rows.map((r) => r.run_id)).size;
    count.textContent = f.kind.value === "dma" ? `${rows.length} rows (${runs} runs × their frequencies)` : `${rows.length} runs`;
    count.dataset.n = String(rows.length);
    drawDma(rows);
  }

  async function search() {
    const mine = ++seq;
    const p = params();
    csv.href = `/api/results?${params("csv")}`;
    history.replaceState(null, "", `#/results?${p}`);
    try {
      const doc = await api(`/api/results?${p}`);
      if (mine !== seq) return;
      err.textContent = "";
      render(doc);
    } catch (e) {
      if (mine === seq) err.textContent = e.message;
    }
  }

  function later() {
    clearTimeout(timer);
    timer = setTimeout(search, 250);
  }

  const filters = el("div", { class: "filters", role: "search" },
    ...Object.entries(f).map(([k, input]) => el("label", { for: input.id }, labels[k], input)), csv);
  const root = el("div", { class: "page results-page" },
    el("section", { class: "card" }, el("h2", {}, "Results across samples ", count), filters, err,
      el("p", { class: "hint", text: "Analysed runs only, in display units, with their samples' fields (GET /api/results); completed runs unless another status is chosen. DMA: one row per run and frequency." })),
    plotCard,
    el("section", { class: "card table-scroll" }, el("table", { class: "list analysis-table", id: "results-table" }, thead, tbody)),
  );

  return {
    root,
    mounted() {
      for (const input of Object.values(f)) input.addEventListener(input.tagName === "SELECT" ? "change" : "input", later);
      csv.addEventListener("click", (ev) => {
        ev.preventDefault();
        download(`/api/results?${params("csv")}`, `${f.kind.value}-results.csv`).catch((e) => (err.textContent = `download failed: ${e.message}`));
      });
      search();
    },
    destroy() {
      clearTimeout(timer);
      if (chart) chart.destroy();
    },
  };
}
