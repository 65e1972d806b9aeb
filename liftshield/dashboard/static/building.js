import { drawShaft, badgesFrom, fillFigures, fmt } from "./shaft.js";
import { linePlot, histogram } from "./plot.js";

const id = decodeURIComponent(location.pathname.split("/")[2] || "");
document.getElementById("title").textContent = `building ${id}`;
document.title = `liftshield — ${id}`;
const conn = document.getElementById("conn");
const banner = document.getElementById("mode-banner");

const NOW = [
  ["step", "step", 0], ["waiting", "waiting", 0], ["avg_wait_s", "avg wait", 1, " s"],
  ["p95_wait_s", "p95 wait", 1, " s"], ["max_wait_s", "max wait", 1, " s"],
  ["served", "served", 0], ["spawned", "spawned", 0], ["utilisation_pct", "utilisation", 0, " %"],
  ["starvation", "waits > 60 s", 0], ["violations", "waits > 120 s", 0],
  ["gateway_repairs", "gateway repairs", 0], ["commands_applied", "commands applied", 0],
  ["local_fallback_steps", "local steps", 0],
];
const CTRL = [
  ["health", "health"], ["model_id", "model"], ["policy", "policy"], ["shield", "shield"],
  ["controller_id", "controller"], ["role", "role"], ["lease", "lease"],
  ["interventions", "interventions", 0], ["shield_fallback_steps", "fallback steps", 0],
  ["last_decision_us", "last decision", 0, " µs"], ["uptime_s", "uptime", 0, " s"],
];

const BANNER = {
  "policy": "Policy in control: every decision passes the shield",
  "fallback": "Shield fallback: nearest-car under the shield until the policy earns trust back",
  "local control": "Local control: the building serves itself with the gateway shield",
  "silent": "Silent: no state from this building for a while",
  "waiting": "Waiting for the building…",
};

function li(list, parts) {
  const item = document.createElement("li");
  for (const [cls, text] of parts) {
    const s = document.createElement("span");
    if (cls) s.className = cls;
    s.textContent = text;
    item.appendChild(s);
  }
  list.appendChild(item);
  return item;
}

function render(f) {
  if (f.missing) { banner.textContent = `No building '${id}' heard yet.`; return; }
  banner.className = `mode-${f.mode.replace(" ", "-")}`;
  banner.textContent = BANNER[f.mode] + (f.local_reason ? ` (${f.local_reason})` : "");
  banner.dataset.mode = f.mode;
  const now = Date.now() / 1000;
  const s = f.state;
  if (s) drawShaft(document.getElementById("shaft"), s,
                   badgesFrom(f.intervention_log, s.cars.length, r => r.seq >= f.seq - 3 || now - r.at < 3));
  const fig = { ...f.figures, step: s ? s.step : undefined,
                utilisation_pct: f.figures.utilisation === undefined ? undefined : 100 * f.figures.utilisation };
  fillFigures(document.getElementById("figures"), NOW, fig);
  const dl = document.getElementById("figures");
  dl.dataset.metricsStep = f.metrics_step;
  dl.dataset.metricsEpisode = f.metrics_episode;
  document.getElementById("figures-note").textContent =
    f.metrics_step >= 0 ? `waits as published at step ${f.metrics_step} of episode ${f.metrics_episode} (${f.traffic})` : "";
  const st = f.status || {};
  fillFigures(document.getElementById("controller"), CTRL, {
    ...st, health: f.health, lease: f.lease_holder ? `${f.lease_holder} #${f.lease_epoch}` : "free",
    shield: st.shield === undefined ? undefined : (st.shield ? "on" : "off"),
    interventions: f.interventions,
  });
  linePlot(document.getElementById("p95-plot"), f.history);
  histogram(document.getElementById("hist-plot"), f.figures.wait_hist);
  const ul = document.getElementById("interventions");
  ul.textContent = "";
  for (const r of f.intervention_log) {
    const item = li(ul, [["", `seq ${r.seq} · E${r.car} · `], ["rule", r.rule], ["", ` ${r.reason} `],
                         ["note", `(${r.source}: ${r.proposed} → ${r.applied})`]]);
    item.dataset.car = r.car; item.dataset.rule = r.rule;
  }
  const ev = document.getElementById("events");
  ev.textContent = "";
  for (const e of f.events)
    li(ev, [["rule", e.event], ["", ` ${e.source} seq ${e.seq} `], ["note", e.detail === "{}" ? "" : e.detail]]);
  document.body.dataset.frames = (+document.body.dataset.frames || 0) + 1;
}

const source = new EventSource(`/events/building/${encodeURIComponent(id)}`);
source.onopen = () => { conn.textContent = "live"; };
source.onerror = () => { conn.textContent = "reconnecting…"; };
source.onmessage = (e) => render(JSON.parse(e.data));
