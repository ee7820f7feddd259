// The /ws/live connection: one per tab, reconnecting; holds the latest rig/run state and the
// current run's ticks, and tells listeners what arrived. Every tab builds the same picture
// from the same stream, so a second tab shows the same live state.

import { api, askToken, liveUrl, token } from "./api.js";
import { TickSeries } from "./series.js";

const POLICY_VIOLATION = 1008; // the console closes a websocket without (the right) token with this code

class LiveStream extends EventTarget {
  constructor() {
    super();
    this.state = null; // {rig, run, view}
    this.series = new TickSeries(10);
    this.connected = false;
    this.lastEvent = null; // last run event {event, run_id, reason}
    this.lastRunId = null;
    this.replacedRunId = null; // the run shown before the current one
    this.framesIn = 0;
    this.ws = null;
    this.retryMs = 500;
  }

  get periodUs() {
    return ((this.state && this.state.rig && this.state.rig.period_s) || 1e-3) * 1e6;
  }

  connect() {
    if (this.ws) return;
    const ws = new WebSocket(liveUrl());
    this.ws = ws;
    let opened = false;
    ws.onopen = () => {
      opened = true;
      this.connected = true;
      this.retryMs = 500;
      this.emit("connection", { connected: true });
    };
    ws.onmessage = (ev) => this.onFrame(JSON.parse(ev.data));
    ws.onclose = async (ev) => {
      this.ws = null;
      this.connected = false;
      this.emit("connection", { connected: false, code: ev.code, reason: ev.reason });
      if (ev.code === POLICY_VIOLATION && /token/i.test(ev.reason)) {
        // The console wants its API token (or a different one): ask once, then reconnect with it.
        await askToken();
      } else if (!opened && !token()) {
        // A refused handshake may also mean a token is needed: a REST call finds out (and asks once).
        try {
          await api("/api/rig");
        } catch (e) {
          if (e.status === 401) await askToken();
        }
      }
      setTimeout(() => this.connect(), this.retryMs);
      this.retryMs = Math.min(5000, this.retryMs * 2);
    };
  }

  emit(type, detail) {
    this.dispatchEvent(new CustomEvent(type, { detail }));
  }

  onFrame(msg) {
    this.framesIn++;
    switch (msg.type) {
      case "state": {
        // The REST /api/rig answer has limits and period; keep them when the stream omits them.
        if (msg.columns) this.series.setColumns(msg.columns); // the console's column table, in its first frame
        const prev = this.state && this.state.rig ? this.state.rig : {};
        this.state = { ...msg, rig: { ...pickStatic(prev), ...msg.rig } };
        if (msg.run && msg.run.id !== this.series.runId) this.startRun(msg.run.id);
        this.emit("state", this.state);
        break;
      }
      case "ticks":
        // A late frame of the run Start switched away from is not shown (it would switch back).
        if (msg.run_id === this.replacedRunId) break;
        if (msg.run_id !== this.series.runId) this.startRun(msg.run_id);
        this.series.push(msg, this.periodUs);
        this.emit("ticks", msg);
        break;
      case "gap":
        if (msg.run_id === this.series.runId) this.series.gap(msg);
        this.emit("gap", msg);
        break;
      case "run":
        if (msg.event === "started") this.startRun(msg.run_id);
        this.lastEvent = msg;
        this.lastRunId = msg.run_id;
        this.emit("run", msg);
        break;
      case "rig":
        this.emit("rig", msg);
        break;
      default:
        break;
    }
  }

  startRun(runId) {
    if (this.series.runId === runId) return;
    this.replacedRunId = this.series.runId;
    this.series.reset(runId);
    this.lastRunId = runId;
    this.emit("newrun", { run_id: runId });
  }

  /** Limits and period from the REST API (not repeated in every frame). */
  async loadRig() {
    const info = await api("/api/rig");
    this.state = { ...(this.state || {}), ...info, rig: { ...(this.state ? this.state.rig : {}), ...info.rig } };
    this.emit("state", this.state);
    return info;
  }
}

function pickStatic(rig) {
  const out = {};
  if (rig.limits) out.limits = rig.limits;
  if (rig.period_s) out.period_s = rig.period_s;
  return out;
}

export const live = new LiveStream();
