// A stored run: its analysis, its data redrawn from the database, metrics, loop timing, snapshots, events, downloads.

import { api, download } from "../api.js";
import { COLORS, timeChart, xyChart } from "../charts.js";
import { CONTROLLER_LABELS, KIND_LABELS, el, fmt, fmtTime, keyResultRows, runBadge, table, timingRows } from "../ui.js";
import { analysisPanel } from "./analysis.js";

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
    try {
      data = await api(`/api/runs/${id}/data?format=json`);
      drawData(data);
    } finally {
      analysis.show(run, data);
    }
  }

  function drawData(doc) {
    const d = doc.data;
    const t = d.t_s;
    status.textContent = `${doc.n} ticks from the database`;
    status.dataset.n = String(doc.n);
    const strain = d.strain.map((v) => v * 100);
    const f = timeChart(boxes.force, { title: "Force", yLabel: "force [µN]", series: [
      { label: "f_cmd", unit: "µN", color: COLORS.cmd, dash: [6, 4] }, { label: "f", unit: "µN", color: COLORS.force }] });
    f.setData([t, d.f_cmd_uN, d.f_uN]);
    const s = timeChart(boxes.strain, { title: "Strain (from the run's first tick)", yLabel: "strain [%]", series: [{ label: "strain", unit: "%", color: COLORS.strain }] });
    s.setData([t, strain]);
    const xy = xyChart(boxes.xy, { title: "Force vs strain", xLabel: "strain [%]", yLabel: "force [µN]", label: "f", color: COLORS.force });
    xy.setData([null, [strain, d.f_uN]]);
    const p = timeChart(boxes.piezo, { title: "Piezo", yLabel: "position [µm]", series: [
      { label: "x_p_cmd", unit: "µm", color: COLORS.cmd, dash: [6, 4] }, { label: "x_p", unit: "µm", color: COLORS.loop }] });
    p.setData([t, d.x_p_cmd_um, d.x_p_um]);
    const c = timeChart(boxes.internals, { title: "Controller internals", yLabel: "position [µm]", y2Label: "force [µN]", series: [
      { label: "x_ff", unit: "µm", color: COLORS.ff }, { label: "x_fb", unit: "µm", color: COLORS.fb },
      { label: "f_cmp", unit: "µN", color: COLORS.cmp, scale: "y2" }] });
    c.setData([t, d.x_ff_um, d.x_fb_um, d.f_cmp_uN]);
    const l = timeChart(boxes.late, { title: "Loop lateness", yLabel: "lateness [µs]", series: [{ label: "late", unit: "µs", color: COLORS.late }] });
    l.setData([t, d.late_us]);
    charts.push(f, s, xy, p, c, l);
  }

  function dl(ev, format) {
    ev.preventDefault();
    download(`/api/runs/${id}/data?format=${format}`, `run-${id}.${format}`).catch((e) => (status.textContent = `download failed: ${e.message}`));
  }

  const root = el("div", { class: "page run-page" },
    el("section", { class: "card" }, head, meta, el("div", { class: "actions" }, csvBtn, jsonBtn), status),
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
      load().catch((e) => (status.textContent = `Cannot load run ${id}: ${e.message}`));
    },
    destroy() {
      for (const c of charts) c.destroy();
      analysis.destroy();
    },
  };
}
