// A stored run: its analysis, its data redrawn from the database, metrics, loop timing, snapshots, events, downloads.

import { api, download } from "../api.js";
import { COLORS, timeChart, xyChart } from "../charts.js";
import { CONTROLLER_LABELS, KIND_LABELS, el, fmt, fmtTime, keyResultRows, runBadge, table, timingRows } from "../ui.js";
import { analysisPanel } from "./analysis.js";

const VIEW_POINTS = 2000;
/** Points the time charts ask for, for the whole run or the window shown (the server keeps each bucket's min and max). */
const ANALYSIS_FULL_TICKS = 200_000;
/** Up to this many ticks the analysis card draws from every tick; a longer run's card draws from the whole-run view. */

function snapshot(title, obj) {
  return el("details", { class: "snapshot" }, el("summary", { text: title }), el("pre", { text: JSON.stringify(obj, null, 2) }));
}

export function runView(id) {
  const head = el("h2", { text: `Run ${id}` });
  const meta = el("div", { class: "run-meta" });
  const status = el("div", { class: "muted", id: "run-data-status", text: "loading data…" });
  const metrics = el("div", { class: "result-tables", id: "run-metrics" });
  const snaps = el("div", { class: "snapshots" });
  const events = el("tbody");
  const boxes = {
    force: el("div", { class: "chart-box", id: "run-chart-force" }),
    strain: el("div", { class: "chart-box", id: "run-chart-strain" }),
    xy: el("div", { class: "chart-box", id: "run-chart-force-strain" }),
    piezo: el("div", { class: "chart-box", id: "run-chart-piezo" }),
    internals: el("div", { class: "chart-box", id: "run-chart-internals" }),
    late: el("div", { class: "chart-box", id: "run-chart-late" }),
  };
  const csvBtn = el("a", { href: `/api/runs/${id}/data?format=csv`, class: "button", id: "download-csv", text: "Download CSV" });
  const jsonBtn = el("a", { href: `/api/runs/${id}/data?format=json`, class: "button", id: "download-json", text: "Download JSON" });
  const parquetBtn = el("a", { href: `/api/runs/${id}/data?format=parquet`, class: "button", id: "download-parquet", text: "Download Parquet" });
  const charts = [];
  const analysis = analysisPanel(id);

  async function load() {
    const run = await api(`/api/runs/${id}`);
    head.textContent = `Run ${run.id} · ${KIND_LABELS[run.kind] || run.kind} · ${CONTROLLER_LABELS[run.controller_kind] || run.controller_kind}`;
    meta.replaceChildren(...[
      runBadge(run, "run-status"),
      " sample ", el("a", { href: `#/samples/${run.sample_id}`, text: run.sample.label || `#${run.sample_id}` }),
      ` · created ${fmtTime(run.created_at)} · started ${fmtTime(run.started_at)} · ended ${fmtTime(run.ended_at)}`,
      run.failure_reason ? el("div", { class: "warn-text", text: run.failure_reason }) : null,
    ].filter(Boolean));
    metrics.replaceChildren(
      el("div", {}, el("h3", { text: "Results" }),
        table([["stored ticks", `${run.stored_ticks} of ${run.expected_ticks} (${fmt(run.stored_ticks * run.period_s, "s")})`], ...keyResultRows(run.key_results || {})])),
      el("div", {}, el("h3", { text: "Loop timing" }), table(timingRows(run.timing))),
    );
    snaps.replaceChildren(
      el("h3", { text: "Snapshots" }),
      snapshot("protocol (µN, s)", run.protocol),
      snapshot("controller (SI)", run.controller),
      snapshot("sample at the start (SI)", run.sample),
      snapshot("rig", run.rig),
      snapshot("all results (SI)", run.results),
    );
    events.replaceChildren(...run.events.map((e) => el("tr", {},
      el("td", { text: fmtTime(e.created_at) }), el("td", { class: "num", text: e.seq ?? "–" }), el("td", { text: e.kind }), el("td", { text: e.message || "" }))));
    let data = null;
    let whole = null;
    try {
      whole = await fetchView(null, null);
      drawData(whole);
      // The analysis draws from every tick where that is cheap, else from the whole-run view.
      data = whole.window.decimated && run.stored_ticks <= ANALYSIS_FULL_TICKS ? await api(`/api/runs/${id}/data?format=json`) : whole;
    } finally {
      analysis.show(run, data);
    }
  }

  // -- the time charts: a view of at most VIEW_POINTS points, asked again for the window shown --------------
  let wholeView = null;
  let shown = null; // {t0, t1} the charts show now
  let asked = 0;
  let timer = null;

  function fetchView(t0, t1) {
    const win = t0 == null ? "" : `&t0_s=${Math.max(0, t0)}&t1_s=${Math.max(0, t1)}`;
    return api(`/api/runs/${id}/data?format=json&max_points=${VIEW_POINTS}${win}`);
  }

  function describe(doc) {
    const w = doc.window;
    status.textContent = w.decimated
      ? `${doc.n} points for ${w.ticks} ticks (${fmt(w.t0_s, "s")} … ${fmt(w.t1_s, "s")}; each pair the min and max of ${w.bucket_ticks} ticks); zoom in for every tick, double-click for the whole run`
      : `${w.ticks} ticks from the database${wholeView && doc !== wholeView ? ` (${fmt(w.t0_s, "s")} … ${fmt(w.t1_s, "s")}; double-click for the whole run)` : ""}`;
    status.dataset.n = String(w.ticks);
    status.dataset.points = String(doc.n);
    status.dataset.decimated = String(w.decimated);
    status.dataset.bucket = String(w.bucket_ticks);
    status.dataset.t0 = String(w.t0_s);
    status.dataset.t1 = String(w.t1_s);
  }

  function onScale(u, key) {
    if (key !== "x" || !shown) return;
    const { min, max } = u.scales.x;
    if (min == null || max == null) return;
    const eps = Math.max(1e-12, (shown.t1 - shown.t0) * 1e-9);
    if (Math.abs(min - shown.t0) <= eps && Math.abs(max - shown.t1) <= eps) return; // the range just set here
    clearTimeout(timer);
    timer = setTimeout(() => showWindow(min, max), 120);
  }

  async function showWindow(t0, t1) {
    const me = ++asked;
    const doc = await fetchView(t0, t1);
    if (me !== asked) return; // a later zoom has been asked for
    setView(doc, { t0, t1 });
  }

  function showWhole() {
    // After uPlot's own double-click (it resets the zoom to the data it holds, which would ask for that window).
    asked++;
    setTimeout(() => {
      clearTimeout(timer);
      asked++;
      if (wholeView) setView(wholeView, null);
    }, 0);
  }

  function setView(doc, range) {
    const d = doc.data;
    const t = d.t_s;
    const first = t.length ? t[0] : 0;
    const last = t.length ? t[t.length - 1] : 0;
    shown = range || { t0: first, t1: last };
    const series = [
      [d.f_cmd_uN, d.f_uN], [d.strain_pct], [d.x_p_cmd_um, d.x_p_um], [d.x_ff_um, d.x_fb_um, d.f_cmp_uN], [d.late_us]];
    timeCharts.forEach((ch, i) => {
      ch.setData([t, ...series[i]]);
      if (range) ch.u.setScale("x", { min: range.t0, max: range.t1 });
    });
    if (xyChartRef) xyChartRef.setData([null, [d.strain_pct, d.f_uN]]);
    describe(doc);
  }

  const timeCharts = [];
  let xyChartRef = null;

  function drawData(doc) {
    wholeView = doc;
    const f = timeChart(boxes.force, { title: "Force", yLabel: "force [µN]", series: [
      { label: "f_cmd", unit: "µN", color: COLORS.cmd, dash: [6, 4] }, { label: "f", unit: "µN", color: COLORS.force }] });
    const s = timeChart(boxes.strain, { title: "Strain (from the run's first tick)", yLabel: "strain [%]", series: [{ label: "strain", unit: "%", color: COLORS.strain }] });
    const xy = xyChart(boxes.xy, { title: "Force vs strain", xLabel: "strain [%]", yLabel: "force [µN]", label: "f", color: COLORS.force });
    const p = timeChart(boxes.piezo, { title: "Piezo", yLabel: "position [µm]", series: [
      { label: "x_p_cmd", unit: "µm", color: COLORS.cmd, dash: [6, 4] }, { label: "x_p", unit: "µm", color: COLORS.loop }] });
    const c = timeChart(boxes.internals, { title: "Controller internals", yLabel: "position [µm]", y2Label: "force [µN]", series: [
      { label: "x_ff", unit: "µm", color: COLORS.ff }, { label: "x_fb", unit: "µm", color: COLORS.fb },
      { label: "f_cmp", unit: "µN", color: COLORS.cmp, scale: "y2" }] });
    const l = timeChart(boxes.late, { title: "Loop lateness", yLabel: "lateness [µs]", series: [{ label: "late", unit: "µs", color: COLORS.late }] });
    timeCharts.push(f, s, p, c, l);
    xyChartRef = xy;
    setView(doc, null);
    for (const ch of timeCharts) {
      // uPlot reads its hooks when it fires them: a zoom (drag) on any time chart asks for that window.
      (ch.u.hooks.setScale ||= []).push(onScale);
      ch.u.over.addEventListener("dblclick", showWhole);
    }
    charts.push(f, s, xy, p, c, l);
  }

  function dl(ev, format) {
    ev.preventDefault();
    download(`/api/runs/${id}/data?format=${format}`, `run-${id}.${format}`).catch((e) => (status.textContent = `download failed: ${e.message}`));
  }

  const root = el("div", { class: "page run-page" },
    el("section", { class: "card" }, head, meta, el("div", { class: "actions" }, csvBtn, jsonBtn, parquetBtn), status),
    analysis.root,
    el("section", { class: "run-charts" }, ...Object.values(boxes)),
    el("section", { class: "card" }, metrics),
    el("section", { class: "card" }, snaps, el("h3", { text: "Events" }),
      el("table", { class: "list" }, el("thead", {}, el("tr", {}, ...["time", "tick", "event", "message"].map((h) => el("th", { text: h })))), events)),
  );

  return {
    root,
    mounted() {
      csvBtn.addEventListener("click", (ev) => dl(ev, "csv"));
      jsonBtn.addEventListener("click", (ev) => dl(ev, "json"));
      parquetBtn.addEventListener("click", (ev) => dl(ev, "parquet"));
      load().catch((e) => (status.textContent = `Cannot load run ${id}: ${e.message}`));
    },
    destroy() {
      for (const c of charts) c.destroy();
      analysis.destroy();
    },
  };
}
