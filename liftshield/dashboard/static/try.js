import { drawShaft, badgesFrom, fillFigures } from "./shaft.js";

const POLICIES = [["nearest", "Nearest car"], ["random", "Random"], ["scan", "SCAN (collective)"],
                  ["etd", "ETD"], ["model", "Shipped model (RL)"], ["adversarial", "Adversary (always top)"]];
const LIVE = [
  ["step", "step", 0], ["waiting", "waiting", 0], ["avg_wait_s", "avg wait", 1, " s"],
  ["max_wait_s", "max wait", 1, " s"], ["served", "served", 0], ["spawned", "spawned", 0],
  ["utilisation_pct", "utilisation", 0, " %"], ["violations", "waits > 120 s", 0],
  ["interventions", "shield interventions", 0],
];
const FINAL = [
  ["avg_wait_s", "avg wait", 2, " s"], ["p95_wait_s", "p95 wait", 1, " s"], ["max_wait_s", "max wait", 1, " s"],
  ["time_to_destination_s", "time to destination", 1, " s"], ["served", "served", 0],
  ["spawned", "spawned", 0], ["violations", "waits > 120 s", 0], ["interventions", "interventions", 0],
  ["drain_steps", "drain steps", 0], ["censored", "still waiting at the drain's end", 0],
];

const $ = (id) => document.getElementById(id);
for (const [sel, def] of [["policy-a", "nearest"], ["policy-b", "random"]]) {
  const s = $(sel);
  if (sel === "policy-b") s.add(new Option("— none (one building) —", ""));
  for (const [v, label] of POLICIES) s.add(new Option(label, v, false, v === def));
}

let source = null, current = null;

function lanesFor(n) {
  const box = $("lanes");
  if (box.children.length === n) return;
  box.textContent = "";
  for (let i = 0; i < n; i++) {
    const lane = document.createElement("div");
    lane.className = "panel lane";
    lane.dataset.lane = i;
    lane.innerHTML = "";
    const h = document.createElement("h3"); h.className = "label";
    const svg = document.createElementNS("http://www.w3.org/2000/svg", "svg");
    svg.setAttribute("class", "shaft");
    const live = document.createElement("dl"); live.className = "figures live";
    const finalH = document.createElement("h3"); finalH.textContent = "final, as liftshield eval"; finalH.hidden = true;
    const fin = document.createElement("dl"); fin.className = "figures final"; fin.hidden = true;
    const ul = document.createElement("ul"); ul.className = "log interventions";
    lane.append(h, svg, live, finalH, fin, ul);
    box.appendChild(lane);
  }
}

function render(f) {
  lanesFor(f.lanes.length);
  $("trial-status").textContent = f.error ? `failed: ${f.error}` : f.done
    ? (f.stopped ? `stopped at step ${f.step}` : `done: ${f.steps} steps, then drained`)
    : `running: step ${f.step} of ${f.steps}`;
  $("trial-status").dataset.done = f.done;
  f.lanes.forEach((l, i) => {
    const lane = $("lanes").children[i];
    lane.querySelector(".label").textContent = l.label;
    const step = l.figures.step;
    drawShaft(lane.querySelector("svg"), l.state,
              badgesFrom(l.interventions, l.state.cars.length, r => r.step >= step - 2));
    fillFigures(lane.querySelector("dl.live"), LIVE, { ...l.figures, utilisation_pct: 100 * l.figures.utilisation });
    const fin = lane.querySelector("dl.final");
    if (l.final) {
      fin.hidden = false; fin.previousElementSibling.hidden = false;
      fillFigures(fin, FINAL, l.final);
    }
    const ul = lane.querySelector("ul");
    ul.textContent = "";
    for (const r of l.interventions.slice(0, 8)) {
      const item = document.createElement("li");
      item.textContent = `step ${r.step} · E${r.car} · ${r.rule}: ${r.reason}`;
      ul.appendChild(item);
    }
  });
  if (f.done) { $("stop").disabled = true; $("race").disabled = false; if (source) source.close(); }
}

$("trial-form").addEventListener("submit", async (e) => {
  e.preventDefault();
  $("trial-error").textContent = "";
  const lanes = [{ policy: $("policy-a").value, shield: $("shield-a").checked }];
  if ($("policy-b").value) lanes.push({ policy: $("policy-b").value, shield: $("shield-b").checked });
  const speed = $("speed").value;
  const body = { lanes, traffic: $("traffic").value, seed: Number($("seed").value),
                 steps: Number($("steps").value), speed: speed === "max" ? "max" : Number(speed) };
  const r = await fetch("/api/trials", { method: "POST", headers: { "Content-Type": "application/json" },
                                         body: JSON.stringify(body) });
  const answer = await r.json();
  if (!r.ok) { $("trial-error").textContent = answer.error; return; }
  if (source) source.close();
  current = answer.id;
  $("lanes").dataset.trial = current;
  $("race").disabled = true; $("stop").disabled = false;
  source = new EventSource(answer.events);
  source.onmessage = (ev) => render(JSON.parse(ev.data));
});

$("stop").addEventListener("click", async () => {
  if (current) await fetch(`/api/trials/${current}/stop`, { method: "POST",
    headers: { "Content-Type": "application/json" }, body: "{}" });
});
