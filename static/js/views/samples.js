// Samples: search, register and edit fibril samples; a sample's page lists its runs with key results.

import { api, ApiError, schema } from "../api.js";
import { SchemaForm, locWithin } from "../schemaform.js";
import { CONTROLLER_LABELS, el, fmt, fmtPm, fmtTime, keyResultRows, KIND_LABELS, runBadge } from "../ui.js";

const SAMPLE_KEY = "fibril.sample";

/** Show a sample API error next to the field it names (422 locs, 409 on the label). */
function showSampleError(form, e, errBox) {
  if (e instanceof ApiError && e.status === 422 && e.fieldErrors.length) {
    form.showErrors(e.fieldErrors.map((d) => ({ path: locWithin(d.loc, ["body"]) || [], msg: d.msg })));
  } else if (e instanceof ApiError && e.status === 409 && /label/.test(e.message)) {
    form.showErrors([{ path: ["label"], msg: e.message }]);
  } else {
    errBox.textContent = e.message;
  }
}

function sampleRow(s) {
  return el("tr", { "data-sample-id": s.id },
    el("td", {}, el("a", { href: `#/samples/${s.id}`, text: s.label })),
    el("td", { text: s.species || "–" }),
    el("td", { text: s.tissue || "–" }),
    el("td", { class: "num", text: `${fmtPm(s.diameter_nm, s.diameter_u_nm, "nm")}${s.diameter_method ? ` (${s.diameter_method})` : ""}` }),
    el("td", { class: "num", text: fmt(s.length_um, "µm") }),
    el("td", { class: "num", text: String(s.run_count) }),
  );
}

export function samplesView() {
  const q = {
    label: el("input", { type: "search", id: "search-label", placeholder: "label contains…", "aria-label": "label contains" }),
    species: el("input", { type: "text", id: "search-species", placeholder: "species", "aria-label": "species" }),
    tissue: el("input", { type: "text", id: "search-tissue", placeholder: "tissue", "aria-label": "tissue" }),
    diameter_min_nm: el("input", { type: "number", min: 0, step: "any", id: "search-dmin", placeholder: "d ≥ [nm]", "aria-label": "diameter at least [nm]" }),
    diameter_max_nm: el("input", { type: "number", min: 0, step: "any", id: "search-dmax", placeholder: "d ≤ [nm]", "aria-label": "diameter at most [nm]" }),
    has_run_kind: el("select", { id: "search-kind", "aria-label": "has a run of kind" },
      el("option", { value: "", text: "any runs" }),
      ...Object.entries(KIND_LABELS).map(([k, v]) => el("option", { value: k, text: `has ${v} run` }))),
  };
  const tbody = el("tbody", { id: "samples-body" });
  const listErr = el("div", { class: "form-error", role: "alert" });
  const count = el("span", { class: "muted" });
  const formBox = el("div", { class: "schema-form sample-fields" });
  const createErr = el("div", { class: "form-error", role: "alert", id: "create-error" });
  const createBtn = el("button", { type: "submit", class: "primary", id: "create-sample-btn", text: "Register sample" });
  const createForm = el("form", { class: "card", novalidate: true, id: "create-sample" }, el("h2", { text: "Register a sample" }), formBox, el("div", { class: "actions" }, createBtn), createErr);
  let form = null;
  let timer = 0;

  async function search() {
    const params = new URLSearchParams();
    for (const [k, input] of Object.entries(q)) if (input.value.trim()) params.set(k, input.value.trim());
    params.set("limit", "1000");
    try {
      const rows = await api(`/api/samples?${params}`);
      tbody.replaceChildren(...rows.map(sampleRow));
      count.textContent = `${rows.length} sample${rows.length === 1 ? "" : "s"}`;
      listErr.textContent = "";
    } catch (e) {
      listErr.textContent = e.message;
    }
  }

  async function create(ev) {
    ev.preventDefault();
    createErr.textContent = "";
    const v = form.value();
    if (!v.ok) return;
    try {
      const s = await api("/api/samples", { method: "POST", body: v.value });
      localStorage.setItem(SAMPLE_KEY, String(s.id));
      location.hash = `#/samples/${s.id}`;
    } catch (e) {
      showSampleError(form, e, createErr);
    }
  }

  const root = el("div", { class: "page samples-page" },
    createForm,
    el("section", { class: "card" },
      el("h2", {}, "Samples ", count),
      el("div", { class: "search-row", role: "search" }, ...Object.values(q)),
      listErr,
      el("table", { class: "list", id: "samples-table" },
        el("thead", {}, el("tr", {}, ...["label", "species", "tissue", "diameter", "length L0", "runs"].map((h) => el("th", { text: h })))),
        tbody)),
  );

  return {
    root,
    async mounted() {
      for (const input of Object.values(q)) input.addEventListener("input", () => {
        clearTimeout(timer);
        timer = setTimeout(search, 200);
      });
      createForm.addEventListener("submit", create);
      search();
      const doc = await schema();
      form = new SchemaForm(doc, doc.components.schemas.SampleCreate, { prefix: "new-sample", nullPlaceholder: "optional" });
      // Label first: it is what the operator types first.
      const label = form.field("label");
      formBox.append(form.formError, label.root, ...form.fields.filter((f) => f !== label).map((f) => f.root));
    },
    destroy() {
      clearTimeout(timer);
    },
  };
}

export function sampleView(id) {
  const head = el("h2", { text: `Sample ${id}` });
  const meta = el("div", { class: "muted" });
  const state = el("div", { id: "sample-state" });
  const formBox = el("div", { class: "schema-form sample-fields" });
  const saveErr = el("div", { class: "form-error", role: "alert" });
  const saved = el("span", { class: "muted", role: "status" });
  const saveBtn = el("button", { type: "submit", class: "primary", id: "save-sample-btn", text: "Save changes" });
  const editForm = el("form", { class: "card", novalidate: true, id: "edit-sample" }, el("h3", { text: "Edit" }), formBox, el("div", { class: "actions" }, saveBtn, saved), saveErr);
  const runsBody = el("tbody", { id: "sample-runs" });
  const runBtn = el("button", { type: "button", class: "primary", id: "run-sample-btn", text: "Run a test on this sample" });
  let form = null;

  async function load() {
    const [doc, s] = await Promise.all([schema(), api(`/api/samples/${id}`)]);
    head.textContent = `Sample ${s.label}`;
    meta.textContent = `id ${s.id} · registered ${fmtTime(s.created_at)} · updated ${fmtTime(s.updated_at)} · ${s.run_count} runs`;
    const slack = s.slack_x_p_um !== null && s.slack_x_p_um !== undefined
      ? `slack at x_p ${fmt(s.slack_x_p_um, "µm", 5)} · L0 ${fmt(s.slack_length_um, "µm", 5)} ± ${fmt(s.slack_uncertainty_um, "µm", 2)} (found ${fmtTime(s.slack_found_at)}; runs measure strain from it)`
      : "slack not measured (runs measure strain from their start)";
    state.replaceChildren(
      s.ruptured ? el("span", { class: "badge", "data-state": "ruptured", id: "sample-ruptured",
        text: `ruptured ${s.ruptured_run_id ? `in run ${s.ruptured_run_id}` : "(marked by hand)"} · ${fmtTime(s.ruptured_at)}` }) : "",
      el("span", { id: "sample-slack", "data-measured": String(Boolean(s.slack_x_p_um !== null && s.slack_x_p_um !== undefined)), text: ` ${slack}` }));
    if (!form) {
      form = new SchemaForm(doc, doc.components.schemas.SampleUpdate, { prefix: "edit-sample", omit: ["ruptured"], keepEmpty: true, nullPlaceholder: "not recorded" });
      const label = form.field("label");
      formBox.append(form.formError, label.root, ...form.fields.filter((f) => f !== label).map((f) => f.root));
    }
    form.setValue(s);
    runsBody.replaceChildren(...(s.runs.length ? [...s.runs].reverse().map(runRow)
      : [el("tr", {}, el("td", { colspan: 7, class: "muted", text: "no runs yet" }))]));
  }

  async function save(ev) {
    ev.preventDefault();
    saveErr.textContent = "";
    saved.textContent = "";
    const v = form.value();
    if (!v.ok) return;
    try {
      await api(`/api/samples/${id}`, { method: "PATCH", body: v.value });
      saved.textContent = "saved";
      await load();
    } catch (e) {
      showSampleError(form, e, saveErr);
    }
  }

  const root = el("div", { class: "page sample-page" },
    el("section", { class: "card" }, head, meta, state, el("div", { class: "actions" }, runBtn, el("a", { href: "#/samples", text: "all samples" }))),
    el("section", { class: "card" }, el("h3", { text: "Runs" }),
      el("table", { class: "list", id: "sample-runs-table" },
        el("thead", {}, el("tr", {}, ...["run", "protocol", "controller", "status", "started", "ticks", "key results"].map((h) => el("th", { text: h })))),
        runsBody)),
    editForm,
  );

  return {
    root,
    mounted() {
      editForm.addEventListener("submit", save);
      runBtn.addEventListener("click", () => {
        localStorage.setItem(SAMPLE_KEY, String(id));
        location.hash = "#/live";
      });
      load().catch((e) => (saveErr.textContent = e.message));
    },
  };
}

function runRow(r) {
  const kr = keyResultRows(r.key_results || {}).filter(([, v]) => v !== "–");
  return el("tr", { "data-run-id": r.id, "data-status": r.status },
    el("td", {}, el("a", { href: `#/runs/${r.id}`, text: `run ${r.id}` })),
    el("td", { text: KIND_LABELS[r.kind] || r.kind }),
    el("td", { text: CONTROLLER_LABELS[r.controller_kind] || r.controller_kind }),
    el("td", {}, runBadge(r)),
    el("td", { text: fmtTime(r.created_at) }),
    el("td", { class: "num", text: String(r.stored_ticks) }),
    el("td", { class: "key-results" }, kr.length ? kr.map(([k, v]) => el("span", { class: "kr" }, el("span", { class: "muted", text: `${k} ` }), v)) : "–"),
  );
}
