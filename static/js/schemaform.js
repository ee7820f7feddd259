// Forms generated from the API's JSON schema (OpenAPI components): labels and units from the
// field descriptions ("… [µN]"), bounds from minimum/maximum/exclusive*, enums as selects,
// nested objects as fieldsets. Values are checked here and again by the server; the server's
// 422 messages are shown next to the field they name.

import { cleanMsg } from "./api.js";

/** Follow a local "$ref" in an OpenAPI document. */
export function deref(doc, s) {
  let guard = 0;
  while (s && s.$ref && guard++ < 20) {
    const parts = s.$ref.replace(/^#\//, "").split("/");
    let node = doc;
    for (const p of parts) node = node[p];
    s = { ...node, ...Object.fromEntries(Object.entries(s).filter(([k]) => k !== "$ref")) };
  }
  return s;
}

/** Split "force held before the step [µN]" into {label, unit}. */
export function labelAndUnit(prop, key) {
  const text = prop.description || prop.title || key;
  const m = text.match(/\[([^\]]+)\]/);
  const label = text.replace(/\s*\[[^\]]+\]/, "").trim();
  return { label: label.charAt(0).toUpperCase() + label.slice(1), unit: m ? m[1] : "" };
}

function nullable(prop) {
  if (Array.isArray(prop.anyOf)) {
    const nonNull = prop.anyOf.filter((a) => a.type !== "null");
    if (nonNull.length === 1 && nonNull.length < prop.anyOf.length) return { ...prop, ...nonNull[0], anyOf: undefined, nullable: true };
  }
  return prop;
}

function fmtNum(v) {
  if (typeof v !== "number") return String(v);
  return Math.abs(v) >= 1e7 ? v.toExponential() : String(v);
}

/** Bounds of a numeric schema as text, e.g. "> 0 … ≤ 1000". */
export function boundsText(p) {
  const lo = p.exclusiveMinimum !== undefined ? `> ${fmtNum(p.exclusiveMinimum)}` : p.minimum !== undefined ? `≥ ${fmtNum(p.minimum)}` : "";
  const hi = p.exclusiveMaximum !== undefined ? `< ${fmtNum(p.exclusiveMaximum)}` : p.maximum !== undefined ? `≤ ${fmtNum(p.maximum)}` : "";
  return [lo, hi].filter(Boolean).join(" … ");
}

/** Why a number breaks a numeric schema, or null. */
export function checkNumber(v, p, unit) {
  const u = unit ? ` ${unit}` : "";
  if (!Number.isFinite(v)) return "enter a number";
  if (p.type === "integer" && !Number.isInteger(v)) return "enter a whole number";
  if (p.minimum !== undefined && v < p.minimum) return `must be at least ${fmtNum(p.minimum)}${u}`;
  if (p.exclusiveMinimum !== undefined && v <= p.exclusiveMinimum) return `must be more than ${fmtNum(p.exclusiveMinimum)}${u}`;
  if (p.maximum !== undefined && v > p.maximum) return `must be at most ${fmtNum(p.maximum)}${u}`;
  if (p.exclusiveMaximum !== undefined && v >= p.exclusiveMaximum) return `must be less than ${fmtNum(p.exclusiveMaximum)}${u}`;
  return null;
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else e.setAttribute(k, v === true ? "" : v);
  }
  e.append(...children.filter((c) => c !== null && c !== undefined));
  return e;
}

class Field {
  constructor(form, path, prop, required) {
    this.form = form;
    this.path = path;
    this.key = path[path.length - 1];
    this.prop = nullable(prop);
    this.required = required;
    const lu = labelAndUnit(this.prop, this.key);
    const label = form.labels[path.join(".")] || lu.label;
    const unit = lu.unit;
    this.unit = unit;
    const id = `${form.prefix}-${path.join("-")}`;
    this.error = el("div", { class: "field-error", role: "alert", "data-error-for": path.join(".") });
    this.input = this.makeInput(id);
    this.input.name = path.join(".");
    this.input.dataset.path = path.join(".");
    const hint = this.hint();
    this.root = el(
      "div",
      { class: "field", "data-field": path.join(".") },
      el("label", { for: id, title: this.key }, el("span", { class: "label-text", text: label }), unit ? el("span", { class: "unit", text: unit }) : null),
      el("div", { class: "input-row" }, this.input, unit ? el("span", { class: "unit-after", text: unit }) : null),
      hint ? el("div", { class: "hint", text: hint }) : null,
      this.error,
    );
    this.input.addEventListener("input", () => this.setError(null));
    this.input.addEventListener("change", () => this.validate());
    if (this.prop.default !== undefined) this.set(this.prop.default);
  }

  get kind() {
    const p = this.prop;
    if (Array.isArray(p.enum)) return "enum";
    if (p.type === "number" || p.type === "integer") return "number";
    if (p.type === "array") return "array";
    if (p.type === "string" && (p.maxLength || 0) > 1000) return "text";
    return "string";
  }

  makeInput(id) {
    const p = this.prop;
    switch (this.kind) {
      case "enum": {
        const s = el("select", { id });
        for (const v of p.enum) s.append(el("option", { value: v, text: this.form.enumLabel(this.key, v) }));
        return s;
      }
      case "number": {
        const attrs = { id, type: "number", inputmode: "decimal", step: p.type === "integer" ? "1" : "any" };
        if (p.minimum !== undefined) attrs.min = p.minimum;
        if (p.maximum !== undefined) attrs.max = p.maximum;
        if (p.nullable) attrs.placeholder = this.form.nullPlaceholder;
        return el("input", attrs);
      }
      case "array":
        return el("input", { id, type: "text", placeholder: "default", spellcheck: "false", autocomplete: "off" });
      case "text":
        return el("textarea", { id, rows: 3, maxlength: p.maxLength });
      default:
        return el("input", { id, type: "text", maxlength: p.maxLength, minlength: p.minLength, autocomplete: "off" });
    }
  }

  hint() {
    const p = this.prop;
    if (this.kind === "number") return boundsText(p);
    if (this.kind === "array") {
      const it = p.items || {};
      const n = [p.minItems !== undefined ? `${p.minItems}` : "", p.maxItems !== undefined ? `${p.maxItems}` : ""].join("–");
      return `comma-separated, ${n} values, each ${boundsText(it)}`;
    }
    return "";
  }

  set(v) {
    if (v === null || v === undefined) this.input.value = "";
    else if (Array.isArray(v)) this.input.value = v.join(", ");
    else this.input.value = String(v);
  }

  setError(msg) {
    this.error.textContent = msg || "";
    const box = msg ? this.root.closest("details") : null;
    if (box) box.open = true;
    this.root.classList.toggle("invalid", Boolean(msg));
    this.input.setAttribute("aria-invalid", msg ? "true" : "false");
  }

  /** {value, error, omit}: the parsed value, or why it is not acceptable. */
  read() {
    const raw = this.input.value.trim();
    const p = this.prop;
    if (raw === "") {
      if (this.required && !p.nullable && p.default === undefined) return { error: "required" };
      return { omit: true };
    }
    switch (this.kind) {
      case "number": {
        if (this.input.validity && this.input.validity.badInput) return { error: "enter a number" };
        const v = Number(raw);
        return { value: v, error: checkNumber(v, p, this.unit) };
      }
      case "array": {
        const parts = raw.split(/[,;\s]+/).filter(Boolean);
        const it = p.items || {};
        const vals = parts.map(Number);
        for (let i = 0; i < vals.length; i++) {
          const e = checkNumber(vals[i], it, this.unit);
          if (e) return { error: `value ${i + 1} (${parts[i]}) ${e}` };
        }
        if (p.minItems !== undefined && vals.length < p.minItems) return { error: `give at least ${p.minItems}` };
        if (p.maxItems !== undefined && vals.length > p.maxItems) return { error: `give at most ${p.maxItems}` };
        return { value: vals };
      }
      default:
        if (p.minLength !== undefined && raw.length < p.minLength) return { error: `at least ${p.minLength} characters` };
        if (p.maxLength !== undefined && raw.length > p.maxLength) return { error: `at most ${p.maxLength} characters` };
        return { value: raw };
    }
  }

  validate() {
    const r = this.read();
    this.setError(r.error || null);
    return r;
  }
}

/** A form for one object schema; `value()` gives {ok, value}; `showServerErrors` maps 422 locs. */
export class SchemaForm {
  constructor(doc, schema, { prefix = "f", omit = [], enumLabels = {}, legend = null, keepEmpty = false, tail = null, labels = {}, nullPlaceholder = "default" } = {}) {
    this.labels = labels;
    this.nullPlaceholder = nullPlaceholder;
    this.doc = doc;
    this.schema = deref(doc, schema);
    this.prefix = prefix;
    this.enumLabels = enumLabels;
    this.keepEmpty = keepEmpty;
    this.fields = [];
    this.groups = {};
    this.formError = el("div", { class: "form-error", role: "alert" });
    this.root = el("div", { class: "schema-form" }, this.formError);
    if (legend) this.root.prepend(el("div", { class: "form-legend", text: legend }));
    // `tail: {legend, keys}` moves secondary top-level fields into a closed <details> at the end.
    this.tail = tail ? new Set(tail.keys) : new Set();
    this.tailBox = tail ? el("details", { class: "group tail" }, el("summary", { text: tail.legend })) : null;
    this.build(this.schema, [], this.root, new Set(omit));
    if (this.tailBox && this.tailBox.children.length > 1) this.root.append(this.tailBox);
  }

  enumLabel(key, v) {
    return (this.enumLabels[key] && this.enumLabels[key][v]) || v;
  }

  build(schema, path, parent, omit) {
    const props = schema.properties || {};
    const required = new Set(schema.required || []);
    for (const [key, raw] of Object.entries(props)) {
      if (omit.has([...path, key].join("."))) continue;
      let prop = deref(this.doc, raw);
      if (prop.const !== undefined) continue;
      if (prop.allOf && prop.allOf.length === 1) prop = { ...deref(this.doc, prop.allOf[0]), ...prop, allOf: undefined };
      if (prop.type === "object" && prop.properties) {
        const fs = el("fieldset", { class: "group", "data-group": [...path, key].join(".") },
          el("legend", { text: prop.description || prop.title || key }));
        parent.append(fs);
        this.groups[[...path, key].join(".")] = fs;
        const sub = deref(this.doc, prop);
        // Defaults of a nested model sit on the referencing property.
        this.build(sub, [...path, key], fs, omit);
        if (raw.default && typeof raw.default === "object") this.setValue(raw.default, [...path, key]);
        continue;
      }
      const f = new Field(this, [...path, key], prop, required.has(key));
      this.fields.push(f);
      (path.length === 0 && this.tail.has(key) ? this.tailBox : parent).append(f.root);
    }
  }

  field(path) {
    const key = Array.isArray(path) ? path.join(".") : path;
    return this.fields.find((f) => f.path.join(".") === key) || null;
  }

  /** Fill fields from an object (a missing key leaves the field as it is). */
  setValue(obj, base = []) {
    for (const [k, v] of Object.entries(obj || {})) {
      if (v && typeof v === "object" && !Array.isArray(v)) this.setValue(v, [...base, k]);
      else {
        const f = this.field([...base, k]);
        if (f) f.set(v);
      }
    }
  }

  clearErrors() {
    this.formError.textContent = "";
    for (const f of this.fields) f.setError(null);
  }

  /** Check every field; {ok, value} with the nested document the API expects. */
  value() {
    this.clearErrors();
    const out = {};
    let ok = true;
    for (const f of this.fields) {
      const r = f.validate();
      if (r.error) {
        ok = false;
        continue;
      }
      if (r.omit && !this.keepEmpty) continue;
      let node = out;
      for (const k of f.path.slice(0, -1)) node = node[k] = node[k] || {};
      node[f.key] = r.omit ? null : r.value;
    }
    if (!ok) {
      const first = this.fields.find((f) => f.root.classList.contains("invalid"));
      if (first) first.input.focus();
    }
    return { ok, value: out };
  }

  /** Show errors [{path, msg}] next to their fields; the rest above the form. Returns how many found a field. */
  showErrors(errors) {
    let placed = 0;
    const general = [];
    for (const { path, msg } of errors) {
      const text = cleanMsg(msg);
      let f = null;
      let rest = [];
      for (let n = path.length; n > 0 && !f; n--) {
        f = this.field(path.slice(0, n));
        rest = path.slice(n);
      }
      if (!f && path.length === 0) {
        // A model-level message names its field first ("step_at_s must be before duration_s").
        const m = text.match(/^([a-z][a-z0-9_]*)\b/);
        if (m) f = this.fields.find((x) => x.key === m[1]) || null;
      }
      if (f) {
        const item = rest.length && typeof rest[0] === "number" ? `value ${rest[0] + 1}: ` : "";
        f.setError(`${item}${text}`);
        placed++;
      } else general.push(text);
    }
    this.formError.textContent = general.join("; ");
    const first = this.fields.find((x) => x.root.classList.contains("invalid"));
    if (first) first.root.scrollIntoView({ block: "nearest" });
    return placed;
  }
}

/** Map a FastAPI error loc to a path inside a sub-form: strip `prefix` (and a union tag), else null. */
export function locWithin(loc, prefix, tag) {
  if (!Array.isArray(loc)) return null;
  for (let i = 0; i < prefix.length; i++) if (loc[i] !== prefix[i]) return null;
  let rest = loc.slice(prefix.length);
  if (tag !== undefined && rest[0] === tag) rest = rest.slice(1);
  return rest;
}
