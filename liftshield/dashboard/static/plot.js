// Rolling plots in plain SVG: a line plot of waits over time and a histogram of recent waits.
import { el } from "./shaft.js";

const W = 420, H = 170, L = 34, B = 20, T = 20, R = 8;

function frame(svg, yMax, label) {
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  svg.setAttribute("width", W);
  svg.setAttribute("height", H);
  el("line", { class: "axis", x1: L, x2: L, y1: T, y2: H - B }, svg);
  el("line", { class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B }, svg);
  for (const v of [0, yMax / 2, yMax])
    el("text", { x: L - 4, y: y(v, yMax) + 3, "text-anchor": "end" }, svg, String(Math.round(v)));
  el("text", { x: L, y: 11 }, svg, label);
}

function y(v, yMax) { return H - B - (v / yMax) * (H - B - T); }

// points: [{p95, max}], oldest first. The 120 s promise is the dashed line.
export function linePlot(svg, points) {
  const vals = points.flatMap(p => [p.p95 || 0, p.max || 0]);
  const yMax = Math.max(130, ...vals) * 1.05;
  frame(svg, yMax, "rolling wait (s): p95 blue, max orange; 120 s dashed");
  el("line", { class: "limit", x1: L, x2: W - R, y1: y(120, yMax), y2: y(120, yMax) }, svg);
  const n = Math.max(points.length - 1, 1);
  const xs = i => L + (i / n) * (W - L - R);
  for (const key of ["max", "p95"]) {
    const d = points.map((p, i) => `${xs(i).toFixed(1)},${y(p[key] || 0, yMax).toFixed(1)}`).join(" ");
    el("polyline", { class: key, points: d }, svg);
  }
  svg.dataset.points = points.length;
}

// counts: passengers per 10 s bin of wait, the last bin open (130 s and over).
export function histogram(svg, counts, binS = 10) {
  counts = counts || [];
  const yMax = Math.max(1, ...counts);
  frame(svg, yMax, `recent waits: passengers per ${binS} s`);
  const bw = (W - L - R) / Math.max(counts.length, 1);
  counts.forEach((c, i) => {
    el("rect", { class: i * binS >= 120 ? "bar over" : "bar", x: L + i * bw + 1, y: y(c, yMax),
                 width: Math.max(1, bw - 2), height: H - B - y(c, yMax) }, svg);
    if (i % 3 === 0) el("text", { x: L + i * bw, y: H - 6 }, svg, String(i * binS));
  });
  svg.dataset.total = counts.reduce((a, b) => a + b, 0);
}
