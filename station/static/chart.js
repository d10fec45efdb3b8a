/* A tiny self-written SVG line chart for the cycle-time trend (no library: the
   dashboard must run offline and a trend of at most a few hundred points needs
   nothing more). drawTrend(svg, points) with points = [{y, cls, title}]; fmtSeconds(s)
   writes a duration as the chart's axis does ("840 ms", "1.25 s"). */
const NS = "http://www.w3.org/2000/svg";

function el(name, attrs, text) {
  const e = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function niceMax(v) {
  if (!(v > 0)) return 1;
  const p = Math.pow(10, Math.floor(Math.log10(v)));
  for (const m of [1, 2, 2.5, 5, 10]) if (m * p >= v) return m * p;
  return 10 * p;
}

export function fmtSeconds(s) {
  if (s === null || s === undefined || !isFinite(s)) return "—";
  return s < 1 ? (s * 1000).toFixed(0) + " ms" : s.toFixed(s < 10 ? 2 : 1) + " s";
}

/** Draw points (oldest first) into an SVG with viewBox 0 0 W H. */
export function drawTrend(svg, points, opts) {
  opts = opts || {};
  const vb = svg.viewBox.baseVal;
  const W = vb.width || 400, H = vb.height || 110;
  const L = 44, R = 6, T = 8, B = 16;
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  if (!points.length) {
    svg.appendChild(el("text", { x: W / 2, y: H / 2, class: "ax", "text-anchor": "middle" },
      "no completed parts yet"));
    return;
  }
  const ys = points.map((p) => p.y);
  const ymax = niceMax(Math.max(...ys) * 1.1);
  const sx = (i) => L + (points.length === 1 ? (W - L - R) / 2 : i * (W - L - R) / (points.length - 1));
  const sy = (v) => T + (H - T - B) * (1 - v / ymax);
  for (const f of [0, 0.5, 1]) {
    const y = sy(ymax * f);
    svg.appendChild(el("line", { x1: L, x2: W - R, y1: y, y2: y, class: "grid" }));
    svg.appendChild(el("text", { x: L - 4, y: y + 3, class: "ax", "text-anchor": "end" }, fmtSeconds(ymax * f)));
  }
  const lo = Math.min(...ys), hi = Math.max(...ys);
  svg.appendChild(el("rect", { x: L, width: W - L - R, y: sy(hi), height: Math.max(1, sy(lo) - sy(hi)), class: "band" }));
  const mean = ys.reduce((a, b) => a + b, 0) / ys.length;
  svg.appendChild(el("line", { x1: L, x2: W - R, y1: sy(mean), y2: sy(mean), class: "mean" }));
  if (points.length > 1) {
    svg.appendChild(el("polyline", { class: "ln",
      points: points.map((p, i) => `${sx(i).toFixed(1)},${sy(p.y).toFixed(1)}`).join(" ") }));
  }
  points.forEach((p, i) => {
    const c = el("circle", { cx: sx(i), cy: sy(p.y), r: 2.6, class: "pt-" + (p.cls || "") });
    if (p.title) c.appendChild(el("title", {}, p.title));
    svg.appendChild(c);
  });
  svg.appendChild(el("text", { x: W - R, y: H - 3, class: "ax", "text-anchor": "end" },
    `last ${points.length} parts` + (opts.label ? " · " + opts.label : "")));
}
