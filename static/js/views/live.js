// Live view: run control (sample, protocol, controller; Start/Abort) and the live charts,
// progress, loop lateness and the embedded 3D rig view.

import { api, ApiError, schema } from "../api.js";
import { COLORS, timeChart, xyChart } from "../charts.js";
import { live } from "../live.js";
import { nominalHelper } from "../nominal.js";
import { locWithin, SchemaForm, deref } from "../schemaform.js";
import { CONTROLLER_LABELS, KIND_LABELS, el, fmt, keyResultRows, table, timingRows } from "../ui.js";

const WINDOWS = [2, 5, 10, 30, 60, 120];
const SAMPLE_KEY = "fibril.sample";
const DRAW_MS = 50; // redraw the charts at most 20 times a second

function protocolSchemas(doc) {
  const p = doc.components.schemas.RunCreate.properties.protocol;
  const union = (p.anyOf || [p]).find((a) => a.oneOf) || p;
  const mapping = union.discriminator.mapping;
  return Object.fromEntries(Object.entries(mapping).map(([kind, ref]) => [kind, deref(doc, { $ref: ref })]));
}

export function liveView() {
  const ui = {};
  const forms = {};
  let doc = null;
  let kind = localStorage.getItem("fibril.kind") || "step";
  let raf = 0;
  let lastDraw = 0;
  let drawnReceived = -1;
  let finished = null; // the last finished run read from the API
  const listeners = [];

  const sampleSel = el("select", { id: "sample-select", "aria-label": "sample" });
  const sampleInfo = el("div", { class: "hint", id: "sample-info" });
  const sampleErr = el("div", { class: "field-error", role: "alert", "data-error-for": "sample_id" });
  const kindSel = el("select", { id: "protocol-kind", "aria-label": "protocol" });
  const protoBox = el("div", { id: "protocol-form" });
  const ctrlBox = el("div", { id: "controller-form" });
  const startBtn = el("button", { type: "submit", class: "primary", id: "start-btn", text: "Start" });
  const abortBtn = el("button", { type: "button", class: "danger", id: "abort-btn", text: "Abort run", disabled: true });
  const holdBtn = el("button", { type: "button", id: "hold-btn", text: "Hold", disabled: true,
    title: "hold the present force: the programme's clock stops until Resume" });
  const resumeBtn = el("button", { type: "button", id: "resume-btn", text: "Resume", disabled: true, hidden: true });
  const startErr = el("div", { class: "form-error", role: "alert", id: "start-error" });

  const control = el("form", { class: "control", novalidate: true, id: "run-form" },
    el("h2", { text: "Run" }),
    el("section", {},
      el("label", { for: "sample-select", class: "section-label", text: "Sample" }),
      el("div", { class: "input-row" }, sampleSel, el("a", { href: "#/samples", class: "small", text: "find / register…" })),
      sampleInfo, sampleErr),
    el("section", {},
      el("label", { for: "protocol-kind", class: "section-label", text: "Protocol" }),
      kindSel, protoBox),
    el("section", {}, el("div", { class: "section-label", text: "Controller" }), ctrlBox),
    el("div", { class: "actions" }, startBtn, abortBtn, holdBtn, resumeBtn),
    startErr,
  );

  // -- the rig panel: operations between runs -------------------------------------------------
  const JOGS = [-10, -1, -0.1, 0.1, 1, 10];
  const jogBtns = JOGS.map((d) => el("button", { type: "button", class: "jog", "data-dx-um": d,
    id: `jog-${d < 0 ? "m" : "p"}${String(Math.abs(d)).replace(".", "")}`, text: `${d > 0 ? "+" : "−"}${Math.abs(d)}`,
    title: `jog the piezo ${d > 0 ? "up (pulls)" : "down"} by ${Math.abs(d)} µm` }));
  const jogTarget = el("input", { type: "number", id: "jog-target", step: "0.1", "aria-label": "piezo target [µm]", placeholder: "x_p [µm]" });
  const jogGo = el("button", { type: "button", id: "jog-go", text: "Go to" });
  const tareBtn = el("button", { type: "button", id: "tare-btn", text: "Tare", title: "zero the force reading on the unloaded cantilever (refused if not at rest)" });
  const unloadBtn = el("button", { type: "button", id: "unload-btn", text: "Unload", title: "bring the force to zero under force control at a bounded rate, then hold" });
  const returnBtn = el("button", { type: "button", id: "return-btn", text: "Return", title: "back to the sample's slack position (or the last run's start)" });
  const slackBtn = el("button", { type: "button", id: "find-slack-btn", text: "Find slack", title: "approach from slack until the force rises above the noise; stores L0 on the chosen sample" });
  const tareInfo = el("div", { class: "hint", id: "tare-info", text: "never tared" });
  const opStatus = el("div", { class: "hint", id: "rig-op-status", role: "status", text: "" });
  const rigPanel = el("fieldset", { class: "rig-panel", id: "rig-panel" },
    el("legend", { text: "Rig" }),
    el("div", { class: "jog-row" }, el("span", { class: "muted", text: "jog µm " }), ...jogBtns),
    el("div", { class: "input-row" }, jogTarget, jogGo),
    el("div", { class: "actions" }, tareBtn, unloadBtn, returnBtn, slackBtn),
    tareInfo, opStatus);
  let offline = false;

  // -- monitor ------------------------------------------------------------------------------
  const progress = el("progress", { id: "run-progress", max: 1, value: 0 });
  ui.runTitle = el("span", { id: "live-run", text: "no run yet" });
  ui.runStatus = el("span", { class: "badge", id: "live-status", text: "idle" });
  ui.elapsed = el("span", { id: "live-elapsed", text: "–" });
  ui.phase = el("span", { id: "live-phase", text: "–" });
  ui.received = el("span", { id: "live-received", text: "0" });
  ui.lateness = el("span", { id: "live-lateness", text: "–" });
  ui.lateTicks = el("span", { id: "live-late-ticks", text: "–" });
  ui.rigNow = el("span", { id: "live-rig", text: "–" });
  ui.runInfo = el("div", { class: "hint", id: "live-run-info", text: "" });
  const windowSel = el("select", { id: "window-select", "aria-label": "time window" },
    WINDOWS.map((w) => el("option", { value: w, text: `${w} s`, selected: w === live.series.windowS })));
  const internalsBox = el("input", { type: "checkbox", id: "internals-toggle" });
  const gapNotice = el("div", { class: "notice", id: "gap-notice", role: "status", hidden: true });
  const results = el("div", { class: "results", id: "live-results" });

  const runbar = el("div", { class: "runbar" },
    el("div", { class: "runbar-main" }, ui.runTitle, ui.runStatus, progress, ui.elapsed, el("span", { class: "muted", text: "phase" }), ui.phase),
    el("div", { class: "runbar-figures" },
      el("span", {}, el("span", { class: "muted", text: "now " }), ui.rigNow),
      el("span", {}, el("span", { class: "muted", text: "ticks received " }), ui.received),
      el("span", { title: "lateness of the loop's ticks in this run: median / 99th percentile / maximum" }, el("span", { class: "muted", text: "loop lateness p50/p99/max " }), ui.lateness),
      el("span", { title: "ticks that started later than one loop period" }, el("span", { class: "muted", text: "late ticks " }), ui.lateTicks),
      el("label", { class: "inline" }, "window ", windowSel),
      el("label", { class: "inline", title: "feed-forward x_ff, feedback x_fb and the MEC compensation f_cmp" }, internalsBox, " controller internals"),
    ),
  );

  const cForce = el("div", { class: "chart-box", id: "chart-force" });
  const cStrain = el("div", { class: "chart-box", id: "chart-strain" });
  const cXY = el("div", { class: "chart-box", id: "chart-force-strain" });
  const cInt = el("div", { class: "chart-box", id: "chart-internals", hidden: true });
  const charts = el("div", { class: "charts" }, cForce, cStrain, cXY, cInt);

  const iframe = el("iframe", { id: "view3d-frame", title: "3D rig view", loading: "lazy" });
  const viewNote = el("div", { class: "hint", id: "view3d-note" });
  const view3d = el("details", { class: "view3d", id: "view3d" },
    el("summary", { text: "3D rig view (µm; cantilever deflection exaggerated)" }), viewNote, iframe);

  const monitor = el("section", { class: "monitor" }, runbar, ui.runInfo, gapNotice,
    el("div", { class: "charts-with-rig" }, charts, rigPanel), results);
  const root = el("div", { class: "live-layout" }, control, monitor, view3d);

  // -- charts -------------------------------------------------------------------------------
  let chForce;
  let chStrain;
  let chXY;
  let chInt;

  function makeCharts() {
    chForce = timeChart(cForce, {
      title: "Force", yLabel: "force [µN]",
      series: [{ label: "f_cmd", unit: "µN", color: COLORS.cmd, dash: [6, 4] }, { label: "f", unit: "µN", color: COLORS.force }],
    });
    chStrain = timeChart(cStrain, { title: "Strain", yLabel: "strain [%]", series: [{ label: "strain", unit: "%", color: COLORS.strain }] });
    chXY = xyChart(cXY, { title: "Force vs strain", xLabel: "strain [%]", yLabel: "force [µN]", label: "f", color: COLORS.force });
    chInt = timeChart(cInt, {
      title: "Controller internals", yLabel: "position [µm]", y2Label: "force [µN]",
      series: [
        { label: "x_ff", unit: "µm", color: COLORS.ff },
        { label: "x_fb", unit: "µm", color: COLORS.fb },
        { label: "f_cmp", unit: "µN", color: COLORS.cmp, scale: "y2" },
      ],
    });
  }

  function draw(force = false) {
    const s = live.series;
    if (!force && s.received === drawnReceived) return;
    drawnReceived = s.received;
    const t = s.view("t_s");
    chForce.setData([t, s.view("f_cmd_uN"), s.view("f_uN")]);
    chStrain.setData([t, s.view("strain_pct")]);
    chXY.setData([null, [s.view("strain_pct"), s.view("f_uN")]]);
    if (!cInt.hidden) chInt.setData([t, s.view("x_ff_um"), s.view("x_fb_um"), s.view("f_cmp_uN")]);
    ui.received.textContent = String(s.received);
    ui.received.dataset.count = String(s.received);
    if (s.received) {
      ui.lateness.textContent = `${fmt(s.latePercentile(0.5), "", 3)} / ${fmt(s.latePercentile(0.99), "", 3)} / ${fmt(s.lateMax, "µs", 3)}`;
      ui.lateTicks.textContent = String(s.lateOver);
    }
  }

  function frame(ts) {
    raf = requestAnimationFrame(frame);
    if (ts - lastDraw < DRAW_MS) return;
    lastDraw = ts;
    draw();
  }

  // -- state --------------------------------------------------------------------------------
  function renderState() {
    const st = live.state || {};
    const rig = st.rig || {};
    const run = st.run;
    const s = live.series;
    // During a run the newest tick is fresher than the rig's idle reading.
    const [f, x] = run && s.length ? [s.cols.f_uN[s.end - 1], s.cols.x_p_um[s.end - 1]] : [rig.force_uN, rig.x_p_um];
    ui.rigNow.textContent = f !== undefined && f !== null ? `${fmt(f, "µN")}, x_p ${fmt(x, "µm", 5)}` : "–";
    const busy = Boolean(run) || (rig.state && rig.state !== "idle");
    startBtn.disabled = busy || offline;
    abortBtn.disabled = !run || offline;
    holdBtn.disabled = !run || Boolean(run && run.held) || offline;
    resumeBtn.hidden = !(run && run.held);
    resumeBtn.disabled = !(run && run.held) || offline;
    rigPanel.disabled = busy || offline;
    renderRig(rig);
    renderRunInfo(run);
    if (run) {
      ui.runTitle.textContent = `run ${run.id}`;
      ui.runTitle.dataset.runId = String(run.id);
      setStatus("running");
      progress.max = run.total_s || 1;
      progress.value = run.elapsed_s || 0;
      ui.elapsed.textContent = `${fmt(run.elapsed_s, "", 4)} / ${fmt(run.total_s, "s", 4)}`;
      ui.phase.textContent = run.phase || "–";
    } else if (rig.state === "estopped" || rig.state === "fault") {
      const stop = rig.stop || {};
      const reason = stop.reason || rig.last_fault || "";
      const at = stop.at ? ` since ${new Date(stop.at).toLocaleTimeString()}` : "";
      ui.phase.textContent = `rig ${rig.state}${reason ? `: ${reason}` : ""}${at}`;
      ui.phase.dataset.stop = rig.state;
    } else if (ui.phase.dataset.stop) {
      ui.phase.textContent = "–"; // re-armed: the stop is over
      ui.phase.dataset.stop = "";
    }
    renderView(st.view);
  }

  function renderRig(rig) {
    const t = rig.tare;
    tareInfo.textContent = t ? `tared ${new Date(t.at).toLocaleTimeString()} · offset ${fmt(t.offset_uN, "µN", 4)} · σ ${fmt(t.std_uN, "µN", 2)}` : "never tared";
    tareInfo.dataset.tared = t ? t.at : "";
    const op = rig.operation;
    if (!op) return;
    opStatus.dataset.op = op.op;
    opStatus.dataset.status = op.status;
    const r = op.result || {};
    let what = `${op.op.replace("_", " ")}: ${op.status}`;
    if (op.status === "done" && op.op === "find_slack") what += ` · slack at ${fmt(r.slack_x_p_um, "µm", 5)}, L0 ${fmt(r.slack_length_um, "µm", 5)} ± ${fmt(r.uncertainty_um, "µm", 2)}`;
    else if (op.status === "done" && op.op === "tare") what += ` · offset ${fmt(r.offset_uN, "µN", 4)}`;
    else if (op.status === "done" && r.x_p_um !== undefined) what += ` · x_p ${fmt(r.x_p_um, "µm", 5)}`;
    if (op.reason) what += ` (${op.reason})`;
    opStatus.textContent = what;
  }

  function renderRunInfo(run) {
    if (!run) {
      ui.runInfo.textContent = "";
      return;
    }
    const p = run.protocol || {};
    const skip = new Set(["kind", "force_limit_uN", "strain_limit_pct", "on_limit"]);
    const values = Object.entries(p).filter(([k, v]) => !skip.has(k) && v !== null && typeof v !== "object")
      .map(([k, v]) => `${k} ${typeof v === "number" ? fmt(v, "", 4) : v}`).join(", ");
    const sample = run.sample ? run.sample.label || `sample ${run.sample.id}` : "–";
    ui.runInfo.textContent = `sample ${sample} · ${KIND_LABELS[run.kind] || run.kind}: ${values} · controller ${CONTROLLER_LABELS[run.controller] || run.controller} · phase ${run.phase}`;
    ui.runInfo.dataset.sample = sample;
    ui.runInfo.dataset.kind = run.kind || "";
  }

  async function rigOp(path, body, label) {
    opStatus.textContent = `${label}…`;
    opStatus.dataset.status = "sent";
    try {
      await api(path, { method: "POST", body: body || {} });
      live.loadRig().catch(() => {});
    } catch (e) {
      opStatus.textContent = `${label} refused: ${e.message}`;
      opStatus.dataset.status = "refused";
    }
  }

  function onConnection(ev) {
    offline = !ev.detail.connected;
    renderState();
  }

  async function hold(resume) {
    const run = live.state && live.state.run;
    if (!run) return;
    try {
      await api(`/api/runs/${run.id}/${resume ? "resume" : "hold"}`, { method: "POST" });
      live.loadRig().catch(() => {});
    } catch (e) {
      startErr.textContent = `${resume ? "Resume" : "Hold"}: ${e.message}`;
    }
  }

  function setStatus(status) {
    ui.runStatus.textContent = status;
    ui.runStatus.dataset.state = status;
  }

  async function onRun(ev) {
    const msg = ev.detail;
    if (msg.event === "started") {
      finished = null;
      results.replaceChildren();
      gapNotice.hidden = true;
      ui.runTitle.textContent = `run ${msg.run_id} (${msg.kind})`;
      ui.runTitle.dataset.runId = String(msg.run_id);
      setStatus("running");
      draw(true);
      return;
    }
    setStatus(msg.event);
    ui.phase.textContent = msg.reason ? `${msg.event}: ${msg.reason}` : msg.event;
    progress.value = msg.event === "completed" ? progress.max : progress.value;
    try {
      finished = await api(`/api/runs/${msg.run_id}`);
      showFinished(finished);
    } catch (e) {
      results.replaceChildren(el("div", { class: "form-error", text: `Could not read run ${msg.run_id}: ${e.message}` }));
    }
  }

  function showFinished(run) {
    const t = run.timing || {};
    if (t.ticks) {
      ui.lateness.textContent = `${fmt(t.lateness_p50_s * 1e6, "", 3)} / ${fmt(t.lateness_p99_s * 1e6, "", 3)} / ${fmt(t.lateness_max_s * 1e6, "µs", 3)}`;
      ui.lateTicks.textContent = String(t.ticks_late_over_period);
      ui.lateness.title = "figures of the whole run, from the console";
    }
    ui.elapsed.textContent = `${fmt(run.stored_ticks * run.period_s, "", 4)} / ${fmt(run.expected_ticks * run.period_s, "s", 4)}`;
    results.replaceChildren(
      el("h3", {}, `Run ${run.id}: ${run.status}`, " · ", el("a", { href: `#/runs/${run.id}`, text: "open the run" }),
        " · ", el("a", { href: `#/samples/${run.sample_id}`, text: `sample ${run.sample.label || run.sample_id}` })),
      el("div", { class: "result-tables" },
        table([["stored ticks", `${run.stored_ticks} of ${run.expected_ticks}`], ...keyResultRows(run.key_results || {})]),
        table(timingRows(run.timing))),
      run.failure_reason ? el("p", { class: "muted", text: run.failure_reason }) : null,
    );
  }

  function onGap(ev) {
    const g = ev.detail;
    gapNotice.hidden = false;
    gapNotice.textContent = `This tab fell behind and missed ${live.series.missed} live ticks (last: ${g.from_seq}–${g.to_seq - 1}). ` +
      "The console stored every tick; the run's page shows them all.";
  }

  let viewUrl = null;
  function renderView(v) {
    if (!v) {
      viewNote.textContent = "The 3D view is off (FIBRIL_VISER_ENABLED=false).";
      return;
    }
    const local = ["127.0.0.1", "localhost", "[::1]"].includes(location.hostname);
    let url = v.url;
    if (!local) {
      if (v.loopback_only) {
        viewNote.textContent = `The 3D view listens on ${v.url} of the console computer only.`;
        return;
      }
      url = `${location.protocol}//${location.hostname}:${v.port}/`;
    }
    viewNote.textContent = `Scene in µm; cantilever deflection drawn ×${v.deflection_gain}. Opens at ${url}`;
    if (url !== viewUrl) {
      viewUrl = url;
      view3d.dataset.url = url;
      if (view3d.open) iframe.src = url;
    }
  }

  // -- control ------------------------------------------------------------------------------
  async function loadSamples() {
    const keep = sampleSel.value || localStorage.getItem(SAMPLE_KEY);
    const samples = await api("/api/samples?limit=1000");
    sampleSel.replaceChildren(el("option", { value: "", text: samples.length ? "— choose a sample —" : "— register a sample first —" }),
      ...samples.map((s) => el("option", { value: s.id, text: `${s.label}${s.species ? ` · ${s.species}` : ""}${s.tissue ? ` · ${s.tissue}` : ""}` })));
    ui.samples = Object.fromEntries(samples.map((s) => [String(s.id), s]));
    if (keep && ui.samples[keep]) sampleSel.value = keep;
    showSample();
  }

  function showSample() {
    const s = ui.samples && ui.samples[sampleSel.value];
    sampleErr.textContent = "";
    sampleInfo.textContent = s ? `L0 ${fmt(s.length_um, "µm")} · d ${fmt(s.diameter_nm, "nm")} · ${s.run_count} runs`
      + (s.slack_length_um ? ` · slack L0 ${fmt(s.slack_length_um, "µm", 5)}` : "") + (s.ruptured ? " · RUPTURED" : "") : "";
    if (s && !s.length_um) sampleErr.textContent = "this sample has no measured length; set it on the sample's page";
    if (sampleSel.value) localStorage.setItem(SAMPLE_KEY, sampleSel.value);
  }

  function showKind() {
    for (const [k, f] of Object.entries(forms)) f.root.hidden = k !== kind;
    localStorage.setItem("fibril.kind", kind);
  }

  function updateControllerNote() {
    const f = ui.ctrlForm;
    const k = f.field("kind").input.value;
    const nominal = f.groups.nominal;
    if (nominal) nominal.classList.toggle("unused", k === "fb");
    if (nominal) nominal.title = k === "fb" ? "FB only does not use the nominal model" : "";
  }

  async function build() {
    doc = await schema();
    const kinds = protocolSchemas(doc);
    for (const k of Object.keys(kinds)) kindSel.append(el("option", { value: k, text: KIND_LABELS[k] || k }));
    if (!kinds[kind]) kind = "step";
    kindSel.value = kind;
    for (const [k, s] of Object.entries(kinds)) {
      forms[k] = new SchemaForm(doc, s, {
        prefix: `p-${k}`,
        enumLabels: { on_limit: { hold: "hold where it is", retract: "retract to the start" } },
        tail: { legend: "Limits and safe state", keys: ["force_limit_uN", "strain_limit_pct", "on_limit"] },
      });
      forms[k].root.dataset.kind = k;
      protoBox.append(forms[k].root);
    }
    showKind();
    const ctrlSchema = deref(doc, doc.components.schemas.RunCreate.properties.controller);
    ui.ctrlForm = new SchemaForm(doc, ctrlSchema, { prefix: "ctrl", enumLabels: { kind: CONTROLLER_LABELS }, labels: { kind: "Control law" } });
    ctrlBox.append(ui.ctrlForm.root);
    const nominalBox = ui.ctrlForm.groups.nominal;
    if (nominalBox) nominalBox.querySelector("legend").after(nominalHelper(ui.ctrlForm, () => (ui.samples && ui.samples[sampleSel.value]) || null));
    ui.ctrlForm.field("kind").input.addEventListener("change", updateControllerNote);
    updateControllerNote();
  }

  async function start(ev) {
    ev.preventDefault();
    startErr.textContent = "";
    sampleErr.textContent = "";
    const pf = forms[kind];
    const p = pf.value();
    const c = ui.ctrlForm.value();
    const sampleId = Number(sampleSel.value);
    if (!sampleId) sampleErr.textContent = "choose a sample";
    if (!p.ok || !c.ok || !sampleId) {
      startErr.textContent = "Correct the marked fields.";
      return;
    }
    const body = { sample_id: sampleId, protocol: { kind, ...p.value }, controller: c.value };
    startBtn.disabled = true;
    try {
      const run = await api("/api/runs", { method: "POST", body });
      // The counters and charts belong to the new run from now on, not to the previous one
      // until its first frame (a no-op if that frame came before this answer).
      live.startRun(run.id);
      ui.runTitle.textContent = `run ${run.id} (${run.kind})`;
      ui.runTitle.dataset.runId = String(run.id);
      setStatus(run.status);
    } catch (e) {
      startBtn.disabled = false;
      if (!(e instanceof ApiError)) {
        startErr.textContent = e.message;
        return;
      }
      showServerErrors(e, pf);
    }
  }

  function showServerErrors(e, pf) {
    const general = [];
    if (e.status === 422 && e.fieldErrors.length) {
      const pErr = [];
      const cErr = [];
      for (const d of e.fieldErrors) {
        const inP = locWithin(d.loc, ["body", "protocol"], kind);
        const inC = locWithin(d.loc, ["body", "controller"]);
        if (inP) pErr.push({ path: inP, msg: d.msg });
        else if (inC) cErr.push({ path: inC, msg: d.msg });
        else if (locWithin(d.loc, ["body", "sample_id"])) sampleErr.textContent = d.msg;
        else general.push(`${(d.loc || []).join(".")}: ${d.msg}`);
      }
      pf.showErrors(pErr);
      ui.ctrlForm.showErrors(cErr);
      startErr.textContent = general.length ? general.join("; ") : "The console refused the run: see the marked fields.";
    } else {
      startErr.textContent = e.message;
    }
  }

  async function abort() {
    const run = live.state && live.state.run;
    if (!run) return;
    try {
      await api(`/api/runs/${run.id}/abort`, { method: "POST" });
    } catch (e) {
      startErr.textContent = `Abort: ${e.message}`;
    }
  }

  function on(type, fn) {
    live.addEventListener(type, fn);
    listeners.push([type, fn]);
  }

  return {
    root,
    mounted() {
      makeCharts();
      draw(true);
      raf = requestAnimationFrame(frame);
      control.addEventListener("submit", start);
      abortBtn.addEventListener("click", abort);
      holdBtn.addEventListener("click", () => hold(false));
      resumeBtn.addEventListener("click", () => hold(true));
      for (const b of jogBtns) b.addEventListener("click", () => rigOp("/api/rig/jog", { dx_um: Number(b.dataset.dxUm) }, `jog ${b.textContent} µm`));
      jogGo.addEventListener("click", () => {
        const v = Number(jogTarget.value);
        if (jogTarget.value === "" || !Number.isFinite(v)) {
          opStatus.textContent = "give a target position in µm";
          return;
        }
        rigOp("/api/rig/jog", { to_um: v }, `jog to ${v} µm`);
      });
      tareBtn.addEventListener("click", () => rigOp("/api/rig/tare", {}, "tare"));
      unloadBtn.addEventListener("click", () => rigOp("/api/rig/unload", {}, "unload"));
      returnBtn.addEventListener("click", () => rigOp("/api/rig/return", {}, "return"));
      slackBtn.addEventListener("click", () => {
        const sid = Number(sampleSel.value);
        if (!sid) {
          sampleErr.textContent = "choose the sample on the rig to find its slack";
          return;
        }
        rigOp(`/api/samples/${sid}/find-slack`, {}, "find slack");
      });
      on("connection", onConnection);
      offline = !live.connected && live.framesIn > 0;
      kindSel.addEventListener("change", () => {
        kind = kindSel.value;
        showKind();
      });
      sampleSel.addEventListener("change", showSample);
      sampleSel.addEventListener("focus", () => loadSamples().catch(() => {}));
      windowSel.addEventListener("change", () => {
        live.series.windowS = Number(windowSel.value);
        live.series.trim();
        draw(true);
      });
      internalsBox.addEventListener("change", () => {
        cInt.hidden = !internalsBox.checked;
        charts.classList.toggle("with-internals", internalsBox.checked);
        draw(true);
      });
      view3d.addEventListener("toggle", () => {
        if (view3d.open && viewUrl && iframe.src !== viewUrl) iframe.src = viewUrl;
      });
      if (window.matchMedia("(min-width: 1800px)").matches) view3d.open = true;
      on("state", renderState);
      on("run", onRun);
      on("gap", onGap);
      on("newrun", () => {
        gapNotice.hidden = true;
        draw(true);
      });
      renderState();
      if (live.series.runId !== null) {
        ui.runTitle.textContent = `run ${live.series.runId}`;
        ui.runTitle.dataset.runId = String(live.series.runId);
      }
      if (live.lastEvent && live.lastEvent.event !== "started" && !(live.state && live.state.run)) onRun({ detail: live.lastEvent });
      build().catch((e) => (startErr.textContent = `Cannot load the API schema: ${e.message}`));
      loadSamples().catch((e) => (sampleErr.textContent = `Cannot load samples: ${e.message}`));
    },
    destroy() {
      cancelAnimationFrame(raf);
      for (const [t, fn] of listeners) live.removeEventListener(t, fn);
      for (const c of [chForce, chStrain, chXY, chInt]) if (c) c.destroy();
    },
  };
}
