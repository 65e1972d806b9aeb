import { fmt } from "./shaft.js";

const body = document.querySelector("#site tbody");
const conn = document.getElementById("conn");

function cell(row, cls, text, value) {
  const td = document.createElement("td");
  td.className = cls;
  td.textContent = text;
  if (value !== undefined && value !== null) td.dataset.value = String(value);
  row.appendChild(td);
  return td;
}

function modelName(b) {
  const policy = (b.policy || "").split("/").pop();
  if (!b.model_id) return "–";
  return policy && policy !== b.model_id ? `${policy} (${b.model_id})` : b.model_id;
}

function render(frame) {
  body.textContent = "";
  document.getElementById("empty").hidden = frame.buildings.length > 0;
  for (const b of frame.buildings) {
    const tr = document.createElement("tr");
    tr.className = "building-row";
    tr.dataset.building = b.building_id;
    const first = cell(tr, "name", "");
    const a = document.createElement("a");
    a.href = `/building/${encodeURIComponent(b.building_id)}`;
    a.textContent = b.building_id;
    first.appendChild(a);
    const mode = cell(tr, "mode", "");
    const badge = document.createElement("span");
    badge.className = `badge mode-${b.mode.replace(" ", "-")}`;
    badge.textContent = b.mode + (b.local_reason ? ` (${b.local_reason})` : "");
    mode.appendChild(badge);
    mode.dataset.value = b.mode;
    cell(tr, "model", modelName(b) + (b.shield === false ? ", shield off" : ""));
    cell(tr, "traffic", b.traffic || "–");
    cell(tr, "step", b.step === null || b.step === undefined ? "–" : `${b.step} (ep ${b.episode})`, b.step);
    cell(tr, "p95", fmt(b.figures.p95_wait_s) + " s", b.figures.p95_wait_s);
    cell(tr, "max", fmt(b.figures.max_wait_s) + " s", b.figures.max_wait_s);
    cell(tr, "violations", String(b.violations), b.violations);
    cell(tr, "interventions", String(b.interventions), b.interventions);
    cell(tr, "gateway", String(b.gateway_repairs), b.gateway_repairs);
    const h = cell(tr, "health", b.health + (b.lease_holder ? ` · lease ${b.lease_holder} #${b.lease_epoch}` : ""), b.health);
    h.classList.add(b.health === "ok" ? "health-ok" : "health-bad");
    cell(tr, "age", b.age_s === null ? "–" : `${fmt(b.age_s)} s ago`, b.age_s);
    body.appendChild(tr);
  }
}

const source = new EventSource("/events/site");
source.onopen = () => { conn.textContent = "live"; };
source.onerror = () => { conn.textContent = "reconnecting…"; };
source.onmessage = (e) => { render(JSON.parse(e.data)); document.body.dataset.frames = (+document.body.dataset.frames || 0) + 1; };
