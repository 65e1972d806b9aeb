// The building drawn in plain SVG: floors, hall buttons and waiting passengers on the left, one
// shaft per car. Built once per shape, then updated in place so the cars glide between frames.
const NS = "http://www.w3.org/2000/svg";
const LEFT = 170, CAR_W = 58, COL_W = 92, TOP = 10;

export function el(name, attrs = {}, parent = null, text = null) {
  const e = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== null) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}

function floorHeight(n) { return Math.max(14, Math.min(34, 560 / n)); }

function build(svg, nFloors, nCars) {
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  const fh = floorHeight(nFloors);
  const width = LEFT + nCars * COL_W + 10, height = TOP * 2 + nFloors * fh + 18;
  svg.setAttribute("viewBox", `0 0 ${width} ${height}`);
  svg.setAttribute("width", width);
  svg.setAttribute("height", height);
  const parts = { nFloors, nCars, fh, floors: [], cars: [] };
  for (let i = 0; i < nCars; i++) {
    const x = LEFT + i * COL_W + (COL_W - CAR_W) / 2;
    el("rect", { class: "shaft-bg", x, y: TOP, width: CAR_W, height: nFloors * fh }, svg);
    el("text", { x: x + CAR_W / 2, y: TOP + nFloors * fh + 14, "text-anchor": "middle",
                 class: "car-name" }, svg, `E${i}`);
  }
  for (let f = 0; f < nFloors; f++) {
    const y = TOP + (nFloors - 1 - f) * fh;
    const g = el("g", { class: "floor", "data-floor": f }, svg);
    el("line", { class: "floor-line", x1: 0, x2: LEFT + nCars * COL_W, y1: y + fh, y2: y + fh }, g);
    el("text", { class: "floor-label", x: 6, y: y + fh / 2 + 4 }, g, String(f));
    const up = el("path", { class: "hall up", d: `M30 ${y + fh / 2 - 1} l5 -6 l5 6 z` }, g);
    const down = el("path", { class: "hall down", d: `M30 ${y + fh / 2 + 2} l5 6 l5 -6 z` }, g);
    const waitText = el("text", { x: 44, y: y + fh / 2 + 4, class: "oldest-wait" }, g, "");
    const dots = el("g", { class: "dots" }, g);
    parts.floors.push({ g, y, up, down, waitText, dots, calls: [] });
    for (let i = 0; i < nCars; i++) {
      const cx = LEFT + i * COL_W + COL_W / 2;
      parts.floors[f].calls.push(el("circle", { class: "car-call", cx: cx + CAR_W / 2 + 6,
                                                cy: y + fh / 2, r: 0 }, svg));
    }
  }
  for (let i = 0; i < nCars; i++) {
    const g = el("g", { class: "car", "data-car": i }, svg);
    const h = Math.max(12, fh - 4);
    el("rect", { class: "body", x: 0, y: 0, width: CAR_W, height: h, rx: 3 }, g);
    const load = el("text", { class: "load", x: CAR_W / 2, y: h / 2 + 4, "text-anchor": "middle" }, g, "");
    const dir = el("text", { class: "direction", x: CAR_W - 2, y: 10, "text-anchor": "end" }, g, "");
    const mode = el("text", { class: "car-mode", x: 2, y: -2 }, g, "");
    const badge = el("g", { class: "intervention-badge", visibility: "hidden" }, g);
    el("rect", { x: -8, y: h - 2, width: CAR_W + 16, height: 13, rx: 2 }, badge);
    const badgeText = el("text", { x: CAR_W / 2, y: h + 8, "text-anchor": "middle" }, badge, "");
    const title = el("title", {}, g, "");
    parts.cars.push({ g, load, dir, mode, badge, badgeText, title, h });
  }
  svg._parts = parts;
  return parts;
}

function utilClass(load, capacity) {
  const u = capacity ? load / capacity : 0;
  return u < 1 / 3 ? "util-low" : u < 2 / 3 ? "util-mid" : "util-high";
}

// state: the snapshot as the wire carries it (docs/protocol.md). badges: per car, the newest
// intervention record to flag on it, or undefined.
export function drawShaft(svg, state, badges = []) {
  if (!state) return;
  const nFloors = state.n_floors, nCars = state.cars.length;
  let p = svg._parts;
  if (!p || p.nFloors !== nFloors || p.nCars !== nCars) p = build(svg, nFloors, nCars);
  const fh = p.fh;
  for (let f = 0; f < nFloors; f++) {
    const fl = p.floors[f];
    fl.up.classList.toggle("lit", !!state.hall_up[f]);
    fl.down.classList.toggle("lit", !!state.hall_down[f]);
    // Per direction: the oldest wait behind each lit button (the snapshot has no per-direction count).
    const waits = [];
    if (state.hall_up[f]) waits.push(`▲${Math.round(state.wait_up[f])}s`);
    if (state.hall_down[f]) waits.push(`▼${Math.round(state.wait_down[f])}s`);
    fl.waitText.textContent = waits.join(" ");
    const n = state.waiting[f];
    fl.g.setAttribute("data-waiting", n);
    while (fl.dots.firstChild) fl.dots.removeChild(fl.dots.firstChild);
    const shown = Math.min(n, 8);
    for (let k = 0; k < shown; k++)
      el("circle", { class: "waiting-dot", cx: 96 + k * 6, cy: fl.y + fh / 2, r: 2.4 }, fl.dots);
    if (n > shown) el("text", { x: 94 + shown * 6, y: fl.y + fh / 2 + 4 }, fl.dots, `+${n - shown}`);
    for (let i = 0; i < nCars; i++)
      fl.calls[i].setAttribute("r", state.cars[i].car_calls[f] ? 3 : 0);
  }
  for (let i = 0; i < nCars; i++) {
    const car = state.cars[i], c = p.cars[i];
    const x = LEFT + i * COL_W + (COL_W - CAR_W) / 2;
    const y = TOP + (nFloors - 1 - car.position) * fh + (fh - c.h) / 2;
    c.g.style.transform = `translate(${x}px, ${y}px)`;
    c.g.setAttribute("class", `car ${utilClass(car.load, state.capacity)}${car.doors_open ? " open" : ""}`);
    c.g.setAttribute("data-load", car.load);
    c.g.setAttribute("data-position", car.position);
    c.load.textContent = `${car.load}/${state.capacity}`;
    c.dir.textContent = car.direction > 0 ? "▲" : car.direction < 0 ? "▼" : "";
    // Optional per-car fields (a car's fault mode, say) are shown as they come.
    c.mode.textContent = car.mode && car.mode !== "normal" ? String(car.mode) : "";
    const rec = badges[i];
    c.badge.setAttribute("visibility", rec ? "visible" : "hidden");
    c.badgeText.textContent = rec ? `⚠ ${rec.rule}` : "";
    c.title.textContent = rec ? `${rec.rule}: ${rec.reason} (proposed ${rec.proposed}, sent to ${rec.applied})`
                              : `E${i}: load ${car.load}/${state.capacity}`;
  }
}

// The newest record per car among `records` (newest first) that pass `recent(record)`.
export function badgesFrom(records, nCars, recent) {
  const out = new Array(nCars);
  for (const r of records || []) if (r.car >= 0 && r.car < nCars && !out[r.car] && recent(r)) out[r.car] = r;
  return out;
}

export function fmt(v, digits = 1) {
  return v === undefined || v === null ? "–" : typeof v === "number" ? v.toFixed(digits) : String(v);
}

// dl.figures rows: [key, label, digits, suffix]
export function fillFigures(dl, rows, values) {
  if (!dl._built) {
    for (const [key, label] of rows) {
      const dt = document.createElement("dt"); dt.textContent = label;
      const dd = document.createElement("dd"); dd.dataset.key = key;
      dl.append(dt, dd);
    }
    dl._built = true;
  }
  for (const [key, , digits, suffix] of rows) {
    const dd = dl.querySelector(`dd[data-key="${key}"]`);
    const v = typeof key === "function" ? key(values) : values[key];
    dd.dataset.value = v === undefined || v === null ? "" : String(v);
    dd.textContent = fmt(v, digits) + (v === undefined || v === null ? "" : (suffix || ""));
  }
}
