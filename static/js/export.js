// Export of a uPlot chart as it is drawn: PNG (the canvas with its title and legend) and SVG (the series as
// polylines or markers, the axes with their ticks and labels, the title and legend), both on white.

function slug(text) {
  return (text || "chart").toLowerCase().replace(/[^a-z0-9]+/g, "-").replace(/^-|-$/g, "").slice(0, 60) || "chart";
}

/** File name of a chart's export: its title as a slug, then the extension. */
export function exportName(title, ext) {
  return `${slug(title)}.${ext}`;
}

function legendEntries(u) {
  return u.series.slice(1).map((s, i) => ({ i: i + 1, s })).filter(({ s }) => s.show !== false && s.label)
    .map(({ i, s }) => ({ label: String(s.label), color: typeof s.stroke === "function" ? s.stroke(u, i) : s.stroke || "#000" }));
}

/** The chart as a PNG data URL: title above, the plotting canvas (axes included), the legend below. */
export function chartPng(u, title = "") {
  const src = u.ctx.canvas;
  const r = src.width / Math.max(1, u.width);
  const legend = legendEntries(u);
  const titleH = title ? Math.round(24 * r) : 0;
  const legendH = legend.length ? Math.round(20 * r) : 0;
  const c = document.createElement("canvas");
  c.width = src.width;
  c.height = src.height + titleH + legendH;
  const ctx = c.getContext("2d");
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, c.width, c.height);
  ctx.fillStyle = "#222";
  ctx.textBaseline = "middle";
  if (title) {
    ctx.font = `600 ${Math.round(14 * r)}px sans-serif`;
    ctx.textAlign = "center";
    ctx.fillText(title, c.width / 2, titleH / 2);
  }
  ctx.drawImage(src, 0, titleH);
  ctx.font = `${Math.round(12 * r)}px sans-serif`;
  ctx.textAlign = "left";
  let x = 8 * r;
  const y = titleH + src.height + legendH / 2;
  for (const { label, color } of legend) {
    ctx.fillStyle = color;
    ctx.fillRect(x, y - 2 * r, 14 * r, 4 * r);
    ctx.fillStyle = "#222";
    ctx.fillText(label, x + 18 * r, y);
    x += (24 + ctx.measureText(label).width / r) * r;
  }
  return c.toDataURL("image/png");
}

function esc(text) {
  return String(text).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;").replace(/"/g, "&quot;");
}

/** Points of series i in CSS px of the whole chart ([] where a value is missing splits the line). */
function seriesRuns(u, i, left, top) {
  const s = u.series[i];
  const [xs, ys] = u.mode === 2 ? u.data[i] : [u.data[0], u.data[i]];
  const xKey = u.mode === 2 ? (s.facets && s.facets[0].scale) || "x" : "x";
  const yKey = u.mode === 2 ? (s.facets && s.facets[1].scale) || "y" : s.scale || "y";
  const runs = [[]];
  let last = null;
  for (let k = 0; k < (xs || []).length; k++) {
    const xv = xs[k];
    const yv = ys[k];
    if (xv == null || yv == null || !Number.isFinite(xv) || !Number.isFinite(yv)) {
      if (runs[runs.length - 1].length) runs.push([]);
      continue;
    }
    const px = left + u.valToPos(xv, xKey);
    const py = top + u.valToPos(yv, yKey);
    // Points closer than a tenth of a pixel to the last one add nothing to the drawing.
    if (last && Math.abs(px - last[0]) < 0.1 && Math.abs(py - last[1]) < 0.1) continue;
    last = [px, py];
    runs[runs.length - 1].push(last);
  }
  return runs.filter((r) => r.length);
}

/** The chart as an SVG document (text): series in data order, axes, ticks and labels, title and legend. */
export function chartSvg(u, title = "") {
  const r = u.ctx.canvas.width / Math.max(1, u.width);
  const titleH = title ? 24 : 0;
  const legend = legendEntries(u);
  const legendH = legend.length ? 20 : 0;
  const w = u.width;
  const h = u.height + titleH + legendH;
  const left = u.bbox.left / r;
  const top = titleH + u.bbox.top / r;
  const pw = u.bbox.width / r;
  const ph = u.bbox.height / r;
  const out = [`<svg xmlns="http://www.w3.org/2000/svg" width="${w}" height="${h}" viewBox="0 0 ${w} ${h}" font-family="sans-serif" font-size="11">`,
    `<rect width="${w}" height="${h}" fill="#fff"/>`];
  if (title) out.push(`<text x="${w / 2}" y="16" text-anchor="middle" font-weight="600" font-size="14">${esc(title)}</text>`);
  out.push(`<rect x="${left}" y="${top}" width="${pw}" height="${ph}" fill="none" stroke="#ccc"/>`);
  u.axes.forEach((axis, ai) => {
    if (axis.show === false) return;
    const key = axis.scale || (ai === 0 ? "x" : "y");
    const splits = axis._splits || [];
    const values = axis._values || [];
    const side = axis.side === undefined ? (ai === 0 ? 2 : 3) : axis.side;
    splits.forEach((v, k) => {
      const label = values[k];
      if (v == null) return;
      const p = u.valToPos(v, key);
      if (side === 2) {
        const x = left + p;
        if (x < left - 0.5 || x > left + pw + 0.5) return;
        out.push(`<line x1="${x}" y1="${top}" x2="${x}" y2="${top + ph}" stroke="#eee"/>`);
        if (label != null && label !== "") out.push(`<text x="${x}" y="${top + ph + 14}" text-anchor="middle">${esc(label)}</text>`);
      } else {
        const y = top + p;
        if (y < top - 0.5 || y > top + ph + 0.5) return;
        if (side === 3) out.push(`<line x1="${left}" y1="${y}" x2="${left + pw}" y2="${y}" stroke="#eee"/>`);
        const x = side === 3 ? left - 4 : left + pw + 4;
        if (label != null && label !== "") out.push(`<text x="${x}" y="${y + 4}" text-anchor="${side === 3 ? "end" : "start"}">${esc(label)}</text>`);
      }
    });
    if (axis.label) {
      if (side === 2) out.push(`<text x="${left + pw / 2}" y="${top + ph + 30}" text-anchor="middle" font-size="12">${esc(axis.label)}</text>`);
      else {
        const x = side === 3 ? 14 : w - 6;
        out.push(`<text transform="translate(${x},${top + ph / 2}) rotate(-90)" text-anchor="middle" font-size="12">${esc(axis.label)}</text>`);
      }
    }
  });
  out.push(`<g clip-path="url(#plot)"><clipPath id="plot"><rect x="${left}" y="${top}" width="${pw}" height="${ph}"/></clipPath>`);
  u.series.forEach((s, i) => {
    if (i === 0 || s.show === false) return;
    const color = (typeof s.stroke === "function" ? s.stroke(u, i) : s.stroke) || "#000";
    const markersOnly = s.width === 0 || (s.pathKind === "markers");
    for (const run of seriesRuns(u, i, left, top)) {
      if (markersOnly || (s.points && s.points.show === true)) {
        for (const [x, y] of run) out.push(`<circle cx="${x.toFixed(2)}" cy="${y.toFixed(2)}" r="3" fill="${s.fill && typeof s.fill === "string" ? s.fill : "#fff"}" stroke="${color}"/>`);
      }
      if (!markersOnly && run.length > 1) {
        const dash = s.dash ? ` stroke-dasharray="${s.dash.join(" ")}"` : "";
        out.push(`<polyline fill="none" stroke="${color}" stroke-width="${s.width || 1}"${dash} points="${run.map(([x, y]) => `${x.toFixed(2)},${y.toFixed(2)}`).join(" ")}"/>`);
      }
    }
  });
  out.push("</g>");
  let x = 8;
  const y = u.height + titleH + legendH / 2;
  for (const { label, color } of legend) {
    out.push(`<rect x="${x}" y="${y - 2}" width="14" height="4" fill="${color}"/><text x="${x + 18}" y="${y + 4}">${esc(label)}</text>`);
    x += 24 + label.length * 6.5;
  }
  out.push("</svg>");
  return out.join("\n");
}

/** Save `href` under `name` (a data or object URL) through a temporary link. */
export function save(href, name) {
  const a = document.createElement("a");
  a.href = href;
  a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
}

/** PNG and SVG buttons on a chart's box (`title`: the chart's, for the image and the file name). */
export function exportButtons(u, title = "") {
  const bar = document.createElement("div");
  bar.className = "chart-export";
  for (const [ext, label] of [["png", "PNG"], ["svg", "SVG"]]) {
    const b = document.createElement("button");
    b.type = "button";
    b.className = `chart-export-${ext}`;
    b.textContent = label;
    b.title = `Save this chart as ${label}`;
    b.addEventListener("click", () => {
      if (ext === "png") save(chartPng(u, title), exportName(title, "png"));
      else {
        const url = URL.createObjectURL(new Blob([chartSvg(u, title)], { type: "image/svg+xml" }));
        save(url, exportName(title, "svg"));
        setTimeout(() => URL.revokeObjectURL(url), 10_000);
      }
    });
    bar.appendChild(b);
  }
  return bar;
}
