// Console shell: hash routes, the status badges, the always-visible E-stop and its shortcut.

import { api, askToken } from "./api.js";
import { live } from "./live.js";
import { banner } from "./ui.js";
import { liveView } from "./views/live.js";
import { resultsView } from "./views/results.js";
import { rigView } from "./views/rig.js";
import { runView } from "./views/run.js";
import { sampleView, samplesView } from "./views/samples.js";

const ROUTES = [
  [/^#\/live$/, () => liveView()],
  [/^#\/samples$/, () => samplesView()],
  [/^#\/samples\/(\d+)$/, (m) => sampleView(Number(m[1]))],
  [/^#\/runs\/(\d+)$/, (m) => runView(Number(m[1]))],
  [/^#\/results(?:\?(.*))?$/, (m) => resultsView(m[1] || "")],
  [/^#\/rig$/, () => rigView()],
];

let current = null;

function route() {
  const hash = location.hash || "#/live";
  for (const [re, make] of ROUTES) {
    const m = hash.match(re);
    if (m) {
      if (current && current.destroy) current.destroy();
      const main = document.getElementById("view");
      main.replaceChildren();
      current = make(m);
      main.append(current.root);
      if (current.mounted) current.mounted();
      const section = hash.split("/")[1].split("?")[0];
      for (const a of document.querySelectorAll("nav a")) a.classList.toggle("active", a.dataset.nav === (section === "runs" ? "samples" : section));
      return;
    }
  }
  location.hash = "#/live";
}

async function estop() {
  const btn = document.getElementById("estop-btn");
  btn.classList.add("pressed");
  try {
    await api("/api/rig/estop", { method: "POST" });
    banner("E-stop: the piezo holds where it is; any run was aborted. Re-arm to continue.", "warn");
  } catch (e) {
    banner(`E-stop request failed: ${e.message}`);
  } finally {
    setTimeout(() => btn.classList.remove("pressed"), 300);
  }
  live.loadRig().catch(() => {});
}

async function rearm() {
  try {
    await api("/api/rig/rearm", { method: "POST" });
    banner("");
  } catch (e) {
    banner(`Re-arm failed: ${e.message}`);
  }
  live.loadRig().catch(() => {});
}

function renderBadges() {
  const s = live.state || {};
  const rig = s.rig || {};
  const rb = document.getElementById("rig-badge");
  rb.textContent = `rig: ${rig.state || "–"}`;
  rb.dataset.state = rig.state || "";
  document.getElementById("rearm-btn").hidden = !(rig.state === "estopped" || rig.state === "fault");
  const run = document.getElementById("run-badge");
  if (s.run) {
    run.textContent = `run ${s.run.id} · running`;
    run.dataset.state = "running";
  } else if (live.lastEvent && live.lastEvent.event !== "started") {
    run.textContent = `run ${live.lastEvent.run_id} · ${live.lastEvent.event}`;
    run.dataset.state = live.lastEvent.event;
  } else {
    run.textContent = "no run";
    run.dataset.state = "";
  }
}

function renderConn({ connected, code, reason }) {
  const b = document.getElementById("conn-badge");
  const needsToken = !connected && code === 1008 && /token/i.test(reason || "");
  b.textContent = connected ? "live" : needsToken ? "token needed (click)" : "console offline";
  b.dataset.state = connected ? "ok" : needsToken ? "down" : "offline";
  b.title = connected ? "live stream from the console" : reason || "the console does not answer; reconnecting by itself";
  document.body.dataset.offline = String(!connected && !needsToken);
  const note = document.getElementById("estop-note");
  note.hidden = connected || needsToken;
  document.getElementById("estop-btn").title = connected ? ESTOP_TITLE
    : "the console cannot be reached: this button cannot stop the rig now; use the rig's own stop";
  if (!connected && !needsToken) {
    const rb = document.getElementById("rig-badge");
    rb.textContent = "rig: unknown";
    rb.dataset.state = "unknown";
  } else if (connected) {
    renderBadges();
  }
}

const ESTOP_TITLE = "E-stop: hold the piezo where it is and abort any run (Ctrl+Space, works in every field)";

/** The websocket closes at once when the server goes; a health poll also catches a console that hangs. */
function watchHealth() {
  setInterval(async () => {
    if (!live.connected) return;
    const ctl = new AbortController();
    const timer = setTimeout(() => ctl.abort(), 1500);
    try {
      const r = await fetch("/api/health", { signal: ctl.signal, cache: "no-store" });
      if (!r.ok && r.status >= 500) throw new Error(String(r.status));
    } catch (e) {
      if (live.ws) live.ws.close();
    } finally {
      clearTimeout(timer);
    }
  }, 1000);
}

function keydown(ev) {
  // Ctrl+Space: quick, works while a field has focus, and typing never produces it.
  if (ev.ctrlKey && (ev.code === "Space" || ev.key === " ") && !ev.repeat) {
    ev.preventDefault();
    estop();
  }
}

function main() {
  document.getElementById("estop-btn").addEventListener("click", estop);
  document.getElementById("rearm-btn").addEventListener("click", rearm);
  document.addEventListener("keydown", keydown, true);
  live.addEventListener("state", renderBadges);
  live.addEventListener("run", renderBadges);
  live.addEventListener("rig", (ev) => {
    if (ev.detail.event === "estop") banner(`E-stop (${ev.detail.reason || "e-stop"}): the piezo holds; re-arm to continue.`, "warn");
    if (ev.detail.event === "rearmed") banner("");
    live.loadRig().catch(() => {});
  });
  live.addEventListener("connection", (ev) => renderConn(ev.detail));
  document.getElementById("conn-badge").addEventListener("click", () => {
    if (!live.connected) askToken(true);
  });
  window.addEventListener("hashchange", route);
  live.connect();
  watchHealth();
  live.loadRig().catch((e) => banner(`Cannot reach the console: ${e.message}`));
  route();
}

main();
