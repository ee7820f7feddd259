// uPlot charts of the analysis: log axes (creep time, DMA frequency) and force–elongation loops;
// units on every axis and legend entry, sized to their container like the charts of charts.js.

import { fmtTick, inOrder, scalesAndAxes, wrap } from "./charts.js";

function legendValue(u, v) {
  return v == null ? "–" : (+v.toPrecision(5)).toString();
}

/** Labels of a log axis at 1, 2 and 5 × 10^k (only 10^k beyond four decades); the grid keeps every split. */
function logLabels(u, splits) {
  const lo = Math.min(...splits.filter((v) => v > 0));
  const hi = Math.max(...splits);
  const keep = hi / lo > 1e4 ? [1] : [1, 2, 5];
  return splits.map((v) => {
    if (!(v > 0)) return null;
    const m = v / 10 ** Math.floor(Math.log10(v) + 1e-9);
    const r = Math.round(m);
    return Math.abs(m - r) < 1e-6 && keep.includes(r) ? v : null;
  });
}

/** Ticks of a log axis: every n × 10^k (n = 1 … 9) inside the scale, so the grid shows each one. */
function logSplits(u, axisIdx, min, max) {
  const out = [];
  if (!(min > 0) || !(max > min)) return out;
  for (let k = Math.floor(Math.log10(min)); k <= Math.ceil(Math.log10(max)); k++) {
    for (let n = 1; n <= 9; n++) {
      const v = +(n * 10 ** k).toPrecision(12);
      if (v >= min && v <= max) out.push(v);
    }
  }
  return out;
}

/** A log scale around [min, max] (one value: a decade around it). */
function logRange(u, min, max) {
  if (!(min > 0) || !(max > 0)) return [0.1, 10];
  const lo = min === max ? min / 3 : min / 1.25;
  const hi = min === max ? max * 3 : max * 1.25;
  return [lo, hi];
}

/**
 * Lines over a log x axis, x shared by all series (mode 1); a series with `points` draws markers
 * only (measured values), the others lines that span the gaps left by the markers' x; `markers`
 * adds markers to a line.
 * series: [{label, unit, color, dash, points, markers, scale, width}]
 */
export function logXChart(el, { title, xLabel, xUnit, yLabel, y2Label, series }) {
  const { scales, axes } = scalesAndAxes(
    { time: false, distr: 3, log: 10, range: logRange },
    { label: xLabel, size: 36, labelSize: 16, values: fmtTick(), splits: logSplits, filter: logLabels },
    yLabel, y2Label, 70);
  const opts = {
    title,
    width: 400,
    height: 220,
    scales,
    axes,
    cursor: { drag: { x: true, y: false } },
    legend: { live: true },
    series: [
      { label: xUnit ? `${xLabel.replace(/\s*\[.*\]$/, "")} [${xUnit}]` : xLabel, value: legendValue },
      ...series.map((s) => ({
        label: s.unit ? `${s.label} [${s.unit}]` : s.label,
        stroke: s.color,
        width: s.points ? 0 : s.width || 1.75,
        dash: s.dash,
        scale: s.scale || "y",
        spanGaps: !s.points,
        paths: s.points ? () => null : undefined,
        points: s.points || s.markers ? { show: true, size: 7, stroke: s.color, fill: s.fill || "#fff", width: 1.5 } : { show: false },
        value: legendValue,
      })),
    ],
  };
  return wrap(el, opts, series.length + 1);
}

/** Options of an x–y chart (uPlot mode 2) whose series are each their own [x, y], drawn as given. */
function xyOptions({ title, xLabel, yLabel, width, height, series }) {
  return {
    title,
    mode: 2,
    width,
    height,
    scales: { x: { time: false, auto: true }, y: { auto: true } },
    axes: [
      { label: xLabel, size: 36, labelSize: 16, values: fmtTick() },
      { label: yLabel, size: 64, labelSize: 16, values: fmtTick() },
    ],
    cursor: { drag: { x: false, y: false }, points: { show: false } },
    legend: { show: true, live: false },
    series: [{}, ...series],
  };
}

/** A series drawn as a line through its points in data order (loops stay loops). */
function inOrderLine(s) {
  return { label: s.label, stroke: s.color, width: s.width || 1.25, dash: s.dash, paths: inOrder, points: { show: false } };
}

/** Force–elongation loops (mode 2): measured ticks in data order and the fitted loop. */
export function loopChart(el, { title, xLabel, yLabel, series }) {
  const opts = xyOptions({ title, xLabel, yLabel, width: 300, height: 220, series: series.map(inOrderLine) });
  return wrap(el, opts, 0, true);
}

/**
 * x values of several series merged onto one sorted axis (uPlot mode 1 data):
 * parts [{x: [...], y: [...]}] → [xs, ys_1, …] with null where a series has no value.
 */
export function mergeOnX(parts) {
  const xs = [...new Set(parts.flatMap((p) => p.x))].sort((a, b) => a - b);
  const index = new Map(xs.map((x, i) => [x, i]));
  const cols = parts.map((p) => {
    const col = new Array(xs.length).fill(null);
    p.x.forEach((x, i) => {
      col[index.get(x)] = p.y[i];
    });
    return col;
  });
  return [xs, ...cols];
}

/** Circles of `r` px at every point of a series (mode 2), stroked and filled as the series says. */
function circles(r) {
  return (u, seriesIdx) => {
    const [xs, ys] = u.data[seriesIdx];
    const path = new Path2D();
    for (let i = 0; i < xs.length; i++) {
      const px = u.valToPos(xs[i], "x", true);
      const py = u.valToPos(ys[i], "y", true);
      path.moveTo(px + r, py);
      path.arc(px, py, r, 0, 2 * Math.PI);
    }
    return { stroke: path, fill: path, clip: null };
  };
}

/**
 * Stress–strain (mode 2): lines in data order and circle markers (`marker: true`, `radius` px), each series its own
 * [x, y]. The chart's data-points counts the first series' points (the measured curve).
 */
export function stressStrainChart(el, { title, xLabel, yLabel, series }) {
  const opts = xyOptions({ title, xLabel, yLabel, width: 400, height: 260, series: series.map((s) => (s.marker
    ? { label: s.label, stroke: s.color, fill: s.fill || s.color, width: 2, pathKind: "markers", paths: circles((s.radius || 6) * (window.devicePixelRatio || 1)), points: { show: false } }
    : inOrderLine(s))) });
  return wrap(el, opts, 0, true);
}
