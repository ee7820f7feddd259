// uPlot charts with units on every axis and in every legend entry; sized to their container.

/* global uPlot */

import { exportButtons } from "./export.js";

export const COLORS = {
  cmd: "#6b7a99",
  force: "#d9480f",
  strain: "#1971c2",
  loop: "#7048e8",
  ff: "#2b8a3e",
  fb: "#c2255c",
  cmp: "#e67700",
  late: "#868e96",
};

export function fmtTick() {
  return (u, vals) => vals.map((v) => (v == null ? "" : `${+v.toPrecision(6)}`));
}

/** Scales and axes of a chart: the given x scale and axis, a left y axis and, with y2Label, a right one. */
export function scalesAndAxes(xScale, xAxis, yLabel, y2Label, ySize = 64) {
  const scales = { x: xScale, y: { auto: true } };
  const axes = [xAxis, { label: yLabel, size: ySize, labelSize: 16, scale: "y", values: fmtTick() }];
  if (y2Label) {
    scales.y2 = { auto: true };
    axes.push({ label: y2Label, side: 1, size: 64, labelSize: 16, scale: "y2", grid: { show: false }, values: fmtTick() });
  }
  return { scales, axes };
}

/**
 * A time chart: x = t [s], one or two y scales.
 * series: [{label, unit, color, dash, scale: "y" | "y2", width}]
 */
export function timeChart(el, { title, series, yLabel, y2Label }) {
  const { scales, axes } = scalesAndAxes(
    { time: false }, { label: "t [s]", size: 36, labelSize: 16, values: fmtTick() }, yLabel, y2Label);
  const opts = {
    title,
    width: 400,
    height: 200,
    scales,
    axes,
    cursor: { drag: { x: true, y: false } },
    legend: { live: true },
    series: [
      { label: "t [s]", value: (u, v) => (v == null ? "–" : v.toFixed(3)) },
      ...series.map((s) => ({
        label: s.unit ? `${s.label} [${s.unit}]` : s.label,
        stroke: s.color,
        width: s.width || 1.25,
        dash: s.dash,
        scale: s.scale || "y",
        points: { show: false },
        show: s.show !== false,
        value: (u, v) => (v == null ? "–" : (+v.toPrecision(5)).toString()),
      })),
    ],
  };
  return wrap(el, opts, series.length + 1);
}

/**
 * Path through every point in data order, for x–y charts (mode 2). uPlot's `paths.linear()` keeps only the
 * min and max of each pixel column, which turns a loop whose x goes back and forth (DMA, unloading, creep
 * recovery) into vertical strokes. Consecutive points on one device pixel are drawn once. The pixel points
 * the last draw went through are kept on the chart (`u.drawnPaths[seriesIdx]`, [xs, ys]) for scripts and tests.
 */
export function inOrder(u, seriesIdx) {
  const [xs, ys] = u.data[seriesIdx];
  const path = new Path2D();
  const dx = [];
  const dy = [];
  let lx = NaN;
  let ly = NaN;
  for (let i = 0; i < xs.length; i++) {
    if (xs[i] == null || ys[i] == null) continue;
    const px = u.valToPos(xs[i], "x", true);
    const py = u.valToPos(ys[i], "y", true);
    if (Math.abs(px - lx) < 0.5 && Math.abs(py - ly) < 0.5) continue;
    if (dx.length === 0) path.moveTo(px, py);
    else path.lineTo(px, py);
    dx.push(px);
    dy.push(py);
    lx = px;
    ly = py;
  }
  u.drawnPaths = u.drawnPaths || {};
  u.drawnPaths[seriesIdx] = [dx, dy];
  return { stroke: path, fill: null, clip: null };
}

/** An x–y chart drawn in data order (uPlot mode 2, `inOrder`), e.g. force vs strain. */
export function xyChart(el, { title, xLabel, yLabel, label, color }) {
  const opts = {
    title,
    mode: 2,
    width: 400,
    height: 200,
    scales: { x: { time: false, auto: true }, y: { auto: true } },
    axes: [
      { label: xLabel, size: 36, labelSize: 16, values: fmtTick() },
      { label: yLabel, size: 64, labelSize: 16, values: fmtTick() },
    ],
    cursor: { drag: { x: false, y: false }, points: { show: false } },
    legend: { show: false },
    series: [{}, { label, stroke: color, width: 1.25, paths: inOrder, points: { show: false } }],
  };
  return wrap(el, opts, 0, true);
}

export function wrap(el, opts, ncols, xy = false) {
  el.classList.add("chart");
  const empty = xy ? [null, ...opts.series.slice(1).map(() => [[], []])] : Array.from({ length: ncols }, () => []);
  const u = new uPlot(opts, empty, el);
  el.appendChild(exportButtons(u, opts.title || ""));
  const chart = {
    u,
    el,
    points: 0,
    setData(data) {
      chart.points = xy ? data[1][0].length : data[0].length;
      el.dataset.points = String(chart.points);
      u.setData(data);
    },
    resize() {
      if (!el.isConnected || el.clientWidth === 0) return;
      const w = Math.max(200, el.clientWidth);
      const h = Math.max(120, el.clientHeight);
      const legend = el.querySelector(".u-legend");
      const title = el.querySelector(".u-title");
      const lh = (legend ? legend.offsetHeight : 0) + (title ? title.offsetHeight : 0);
      u.setSize({ width: w, height: Math.max(100, h - lh - 4) });
    },
    destroy() {
      ro.disconnect();
      u.destroy();
    },
  };
  let pending = false;
  let last = "";
  // Resize on the next frame, and only when the box really changed (no observer feedback loop).
  const ro = new ResizeObserver(() => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      const key = `${el.clientWidth}x${el.clientHeight}`;
      if (key !== last) {
        last = key;
        chart.resize();
      }
    });
  });
  ro.observe(el);
  el.chart = chart; // for scripts and tests: the data a chart was given, the paths it drew
  return chart;
}
