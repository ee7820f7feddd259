// Columnar tick store for the live charts: every tick of the current run inside a moving
// window (seconds of run time), in display units, as Float64Arrays that grow by doubling.

export const COLUMNS = ["t_s", "f_cmd_uN", "f_uN", "x_p_cmd_um", "x_p_um", "strain_pct", "x_ff_um", "x_fb_um", "f_cmp_uN", "late_us"];

const FINE_US = 2000; // 1 µs bins below
const COARSE_US = 100;
const LATE_BINS = FINE_US + 1980; // up to 200 ms

function lateBin(us) {
  if (!(us > 0)) return 0;
  if (us < FINE_US) return Math.floor(us);
  return Math.min(LATE_BINS - 1, FINE_US + Math.floor((us - FINE_US) / COARSE_US));
}

function binLow(i) {
  return i < FINE_US ? i : FINE_US + (i - FINE_US) * COARSE_US;
}

export class TickSeries {
  constructor(windowS = 10) {
    this.windowS = windowS; // 0 = the whole run
    this.reset(null);
  }

  reset(runId) {
    this.runId = runId;
    this.cap = 4096;
    this.cols = Object.fromEntries(COLUMNS.map((c) => [c, new Float64Array(this.cap)]));
    this.start = 0;
    this.end = 0;
    this.received = 0; // ticks received for this run
    this.missed = 0; // ticks announced missing by "gap" frames
    this.nextSeq = null;
    this.gaps = [];
    // Running lateness figures over every tick received in this run.
    this.lateMax = 0;
    this.lateOver = 0;
    this.lateHist = new Uint32Array(LATE_BINS); // 1 µs bins up to 2 ms, then 100 µs bins up to 200 ms
  }

  get length() {
    return this.end - this.start;
  }

  _grow(n) {
    const live = this.end - this.start;
    if (this.end + n <= this.cap) return;
    const need = live + n;
    let cap = this.cap;
    while (cap < need * 1.5) cap *= 2;
    for (const c of COLUMNS) {
      const a = new Float64Array(cap);
      a.set(this.cols[c].subarray(this.start, this.end));
      this.cols[c] = a;
    }
    this.cap = cap;
    this.start = 0;
    this.end = live;
  }

  /** Append a "ticks" frame (columnar, display units); `periodUs` counts ticks later than one period. */
  push(frame, periodUs) {
    const n = frame.n;
    if (!n) return;
    this._grow(n);
    const e = this.end;
    const c = this.cols;
    for (let i = 0; i < n; i++) {
      c.t_s[e + i] = frame.t_s[i];
      c.f_cmd_uN[e + i] = frame.f_cmd_uN[i];
      c.f_uN[e + i] = frame.f_uN[i];
      c.x_p_cmd_um[e + i] = frame.x_p_cmd_um[i];
      c.x_p_um[e + i] = frame.x_p_um[i];
      c.strain_pct[e + i] = frame.strain[i] * 100;
      c.x_ff_um[e + i] = frame.x_ff_um[i];
      c.x_fb_um[e + i] = frame.x_fb_um[i];
      c.f_cmp_uN[e + i] = frame.f_cmp_uN[i];
      const late = frame.late_us[i];
      c.late_us[e + i] = late;
      if (late > this.lateMax) this.lateMax = late;
      if (late > periodUs) this.lateOver++;
      this.lateHist[lateBin(late)]++;
    }
    this.end = e + n;
    this.received += n;
    this.nextSeq = frame.seq0 + n;
    this.trim();
  }

  gap(frame) {
    const n = frame.to_seq - frame.from_seq;
    this.missed += n;
    this.gaps.push([frame.from_seq, frame.to_seq]);
    this.nextSeq = frame.to_seq;
  }

  trim() {
    if (!this.windowS || this.end === this.start) return;
    const t = this.cols.t_s;
    const tmin = t[this.end - 1] - this.windowS;
    let s = this.start;
    if (t[s] >= tmin) return;
    // Binary search for the first tick inside the window.
    let lo = s;
    let hi = this.end - 1;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (t[mid] < tmin) lo = mid + 1;
      else hi = mid;
    }
    this.start = lo;
  }

  view(col) {
    return this.cols[col].subarray(this.start, this.end);
  }

  /** Lateness percentile [µs] over the run so far (1 µs resolution below 2 ms, 100 µs above; capped at 200 ms). */
  latePercentile(q) {
    const total = this.received;
    if (!total) return null;
    const target = q * total;
    let acc = 0;
    for (let i = 0; i < this.lateHist.length; i++) {
      acc += this.lateHist[i];
      if (acc >= target) return binLow(i);
    }
    return binLow(this.lateHist.length - 1);
  }
}
