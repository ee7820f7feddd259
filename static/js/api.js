// REST client of the console: JSON in and out, errors as ApiError, bearer token on 401.

const TOKEN_KEY = "fibril.token";

export class ApiError extends Error {
  constructor(status, detail) {
    super(ApiError.describe(status, detail));
    this.status = status;
    this.detail = detail;
  }

  /** Field errors of a 422 as [{loc: [...], msg}] (empty otherwise). */
  get fieldErrors() {
    return Array.isArray(this.detail) ? this.detail : [];
  }

  static describe(status, detail) {
    if (typeof detail === "string") return detail;
    if (Array.isArray(detail)) return detail.map((d) => `${(d.loc || []).join(".")}: ${cleanMsg(d.msg)}`).join("; ");
    return `HTTP ${status}`;
  }
}

/** Pydantic prefixes model-level messages with "Value error, "; people do not need it. */
export function cleanMsg(msg) {
  return String(msg || "").replace(/^Value error, /, "");
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

let tokenPrompt = null;
let dismissed = false;

/** Ask the operator for the API token once (concurrent 401s share one dialog; after Cancel only when `force`). */
export function askToken(force = false) {
  if (tokenPrompt) return tokenPrompt;
  if (dismissed && !force) return Promise.resolve(false);
  tokenPrompt = new Promise((resolve) => {
    const dlg = document.getElementById("token-dialog");
    const input = dlg.querySelector("input");
    input.value = "";
    dlg.querySelector("form").onsubmit = (ev) => {
      ev.preventDefault();
      const t = input.value.trim();
      if (t) sessionStorage.setItem(TOKEN_KEY, t);
      dismissed = !t;
      dlg.close();
      resolve(Boolean(t));
    };
    dlg.addEventListener("cancel", () => {
      dismissed = true;
      resolve(false);
    }, { once: true });
    dlg.showModal();
    input.focus();
  }).finally(() => {
    tokenPrompt = null;
  });
  return tokenPrompt;
}

function headers(extra) {
  const h = { Accept: "application/json", ...(extra || {}) };
  const t = token();
  if (t) h.Authorization = `Bearer ${t}`;
  return h;
}

/** fetch with the token; on 401 asks for it once and retries. */
export async function rawFetch(path, opts = {}, retried = false) {
  const res = await fetch(path, { ...opts, headers: headers(opts.headers) });
  if (res.status === 401 && !retried) {
    if (await askToken()) return rawFetch(path, opts, true);
  }
  return res;
}

/** A JSON request; resolves to the parsed body or throws ApiError. */
export async function api(path, { method = "GET", body } = {}) {
  const opts = { method };
  if (body !== undefined) {
    opts.body = JSON.stringify(body);
    opts.headers = { "Content-Type": "application/json" };
  }
  const res = await rawFetch(path, opts);
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) throw new ApiError(res.status, data && typeof data === "object" ? data.detail : data);
  return data;
}

/** The websocket URL of the live stream, with the token as a query parameter. */
export function liveUrl() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const t = token();
  return `${proto}//${location.host}/ws/live${t ? `?token=${encodeURIComponent(t)}` : ""}`;
}

let openapi = null;

/** The API's OpenAPI document (cached). */
export async function schema() {
  if (!openapi) openapi = await api("/openapi.json");
  return openapi;
}

/** Download a resource through fetch (so the token header is sent) as a file. */
export async function download(path, filename) {
  const res = await rawFetch(path);
  if (!res.ok) throw new ApiError(res.status, await res.text());
  const blob = await res.blob();
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}
