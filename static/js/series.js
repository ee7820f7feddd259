// Columnar tick store for the live charts: every tick of the current run inside a moving
// window (seconds of run time), in display units, as Float64Arrays that grow by doubling.
// The columns are the console's own table (the "columns" of its first "state" frame, also
// GET /api/ticks/columns); the store adds strain_pct (strain × 100) for the charts.

const DERIVED = ["strain_pct"];
const EMPTY = new Float64Array(0);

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
    this.columns = []; // display columns of a ticks frame (seq excluded: frames carry seq0)
    this.reset(null);
  }

  /** Take the console's column table (a list of {name, unit, ...}); a change clears the store. */
  setColumns(table) {
    const names = table.map((c) => c.name).filter((n) => n !== "seq");
    if (names.join() === this.columns.join()) return;
    this.columns = names;
    this.reset(this.runId);
  }

  get stored() {
    return [...this.columns, ...DERIVED];
  }

  reset(runId) {
    this.runId = runId;
    this.cap = 4096;
    this.cols = Object.fromEntries(this.stored.map((c) => [c, new Float64Array(this.cap)]));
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
    for (const c of this.stored) {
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
    for (const name of this.columns) {
      const src = frame[name];
      if (src) c[name].set(src, e);
    }
    for (let i = 0; i < n; i++) {
      c.strain_pct[e + i] = frame.strain[i] * 100;
      const late = frame.late_us[i];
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
    const t = this.cols.t_s;
    if (!this.windowS || this.end === this.start || !t) return;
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
    const c = this.cols[col];
    return c ? c.subarray(this.start, this.end) : EMPTY; // before the console's column table arrives: nothing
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
