"""The promotion gate: a registered version becomes champion only if, with it as the policy, it
passes every check below; the evidence (JSON + markdown) is kept with the version.

Checks, in the order they run (cheap first; all run, so a refusal names every failure):
- `latency`: p99 of the ONNX runner's `decide` on real states against a stated budget.
- `onnx-parity`: Q-values of the ONNX file against its checkpoint, where one is registered (torch
  is imported here only, lazily; a site without torch records the check as skipped and why).
- `paired-evaluation`: shield on, on fresh seeds, against the current champion and ETD; a
  regression beyond the margin, judged by the upper end of the paired 95% interval, refuses.
- `safety-suite`: tests/test_shield_suite.py with the candidate as the policy (LIFTSHIELD_CANDIDATE).
- `falsifier`: `liftshield falsify` for a stated budget on the candidate's building shape.

A check is `pass`, `fail`, `unavailable` (could not run: it fails the gate, never passes it),
`n/a` (nothing to check: no checkpoint registered), `skipped` (parity without torch) or `not run`
(after a failure, with --fail-fast). The gate passes only when every check is pass, n/a or skipped.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field, replace
from importlib.util import find_spec
from pathlib import Path

import numpy as np

from ..controller.onnx_policy import OnnxPolicy
from ..errors import UsageError
from ..policies import make_policy, shielded
from ..sim.building import Building
from ..sim.config import PATTERNS, BuildingConfig
from ..sim.dispatch import ETDDispatcher
from ..sim.evaluate import TRAIN_SEED_BASE, evaluate
from ..sim.metrics import paired_difference
from .monitors import RecordingCallWaits, p95

REPO = Path(__file__).resolve().parents[2]
SUITE = REPO / "tests" / "test_shield_suite.py"
CANDIDATE_ENV = "LIFTSHIELD_CANDIDATE"
CANDIDATE_TEST = "test_candidate_is_the_policy"  # proves the suite ran the candidate
EVAL_SEED = 500_000  # gate seeds: clear of eval 0..49, tuning 500..7999, training >= 1e6, falsifier 5e8
RESERVED_BELOW = 100_001  # evaluation, tuning and the hypothesis suite's seeds (0..100,000) live below
OK = ("pass", "n/a", "skipped")


@dataclass(frozen=True)
class Budget:
    """What the gate spends. `full` is the default; `smoke` is for tests and dry runs (its
    evidence says so: a smoke pass is weaker evidence, and the budget is in the record)."""
    suite_profile: str = "thorough"  # hypothesis profile of the safety suite (tests/conftest.py)
    suite_timeout_s: float = 3600.0
    falsify_episodes: int = 400
    falsify_seconds: float = 600.0
    eval_seed: int = EVAL_SEED  # seeds eval_seed .. eval_seed + eval_seeds - 1, every pattern
    eval_seeds: int = 50
    margin_pct: float = 5.0  # allowed regression: this share of the baseline's average wait
    # A controller serving 20 buildings one after another within the building's 500 ms deadline
    # has 25 ms a decision; 20 ms for the runner leaves 5 ms for the shield (docs/deployment.md).
    latency_p99_ms: float = 20.0
    latency_states: int = 2400
    parity_states: int = 2400


BUDGETS = {
    "full": Budget(),
    "smoke": Budget(suite_profile="ci", suite_timeout_s=600.0, falsify_episodes=24, falsify_seconds=60.0,
                    eval_seeds=8, latency_states=600, parity_states=600),
}


def check_budget(b: Budget) -> Budget:
    if b.suite_profile not in ("ci", "thorough"):
        raise UsageError(f"--suite-profile: expected ci or thorough, got {b.suite_profile!r}")
    if not 2 <= b.eval_seeds <= 10_000:
        raise UsageError(f"--eval-seeds must lie in 2..10000 (a paired interval needs two), got {b.eval_seeds}")
    if b.eval_seed < RESERVED_BELOW or b.eval_seed + b.eval_seeds > TRAIN_SEED_BASE:
        raise UsageError(f"--eval-seed: seeds {b.eval_seed}..{b.eval_seed + b.eval_seeds - 1} must lie in "
                         f"{RESERVED_BELOW}..{TRAIN_SEED_BASE - 1} (below: evaluation, tuning and test seeds; above: training)")
    if not 1 <= b.falsify_episodes <= 1_000_000 or not 0 < b.falsify_seconds <= 86_400:
        raise UsageError("--falsify-episodes must lie in 1..1000000 and --falsify-seconds in (0, 86400]")
    if not 0 <= b.margin_pct <= 100:
        raise UsageError(f"--margin-pct must lie in 0..100, got {b.margin_pct}")
    if not 0 < b.latency_p99_ms <= 10_000:
        raise UsageError(f"--latency-p99-ms must lie in (0, 10000], got {b.latency_p99_ms}")
    return b


@dataclass
class Check:
    name: str
    status: str
    figure: str
    seconds: float = 0.0
    detail: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status in OK


@dataclass
class Candidate:
    """What the gate judges: a registered version, its file and its building."""
    version: int
    path: Path
    sha256: str
    config: BuildingConfig
    manifest: dict
    champion: int | None = None  # the version it would replace (for this building or the site)
    champion_path: Path | None = None
    champion_sha256: str | None = None


def run_gate(c: Candidate, budget: Budget, progress=None, fail_fast: bool = False) -> list[Check]:
    """Every check in turn; with `fail_fast` the ones after the first failure are `not run`."""
    checks: list[Check] = []
    for name, fn in CHECKS:
        if fail_fast and any(not ch.ok for ch in checks):
            result = Check(name, "not run", "stopped at the first failure (--fail-fast)")
        else:
            t0 = time.perf_counter()
            try:
                result = fn(c, budget)
            except UsageError as err:  # a check that could not run says why, and fails the gate
                result = Check(name, "unavailable", str(err))
            except Exception as err:  # a fault inside a check fails closed, with what it was
                result = Check(name, "unavailable", f"the check crashed: {type(err).__name__}: "
                               f"{str(err).splitlines()[0][:160] if str(err) else ''}")
            result.seconds = round(time.perf_counter() - t0, 1)
        checks.append(result)
        if progress:
            progress(result)
    return checks


# -- real states ------------------------------------------------------------------------------

def recorded_states(config: BuildingConfig, dispatcher, n: int, seed: int) -> list[list]:
    """At least n states, as episodes (lists in time order), from `dispatcher` driving the
    building on every pattern in turn, seeds seed, seed+1, ..."""
    episodes, total, k = [], 0, 0
    while total < n:
        pattern = PATTERNS[k % len(PATTERNS)]
        building = Building(config, pattern)
        state = building.reset(seed + k)
        dispatcher.reset(seed + k)
        states = []
        for _ in range(config.episode_steps):
            states.append(state)
            building.step(dispatcher.decide(state))
            state = building.state()
        episodes.append(states)
        total += len(states)
        k += 1
    return episodes


def _ms(samples: list[float], q: float) -> float:
    return float(np.percentile(np.array(samples) * 1e3, q))


def check_latency(c: Candidate, b: Budget) -> Check:
    from ..shield import ShieldedDispatcher

    policy = OnnxPolicy(c.path, c.config)
    episodes = recorded_states(c.config, ShieldedDispatcher(policy.fresh(), c.config), b.latency_states,
                               b.eval_seed)
    raw, cpu, guarded = [], [], []
    for states in episodes:
        runner, shield = policy.fresh(), ShieldedDispatcher(policy.fresh(), c.config)
        runner.reset(0)
        shield.reset(0)
        for i, state in enumerate(states):
            c0, t0 = time.thread_time(), time.perf_counter()
            runner.decide(state)
            t1, c1 = time.perf_counter(), time.thread_time()
            shield.decide(state)
            t2 = time.perf_counter()
            if raw or i >= 5:  # the first calls of a session warm its caches
                raw.append(t1 - t0)
                cpu.append(c1 - c0)
                guarded.append(t2 - t1)
    p99 = _ms(raw, 99)
    ok = p99 <= b.latency_p99_ms
    detail = {"states": len(raw), "p50_ms": round(_ms(raw, 50), 3), "p99_ms": round(p99, 3),
              "max_ms": round(max(raw) * 1e3, 3), "budget_p99_ms": b.latency_p99_ms,
              "cpu_p99_ms": round(_ms(cpu, 99), 3),  # this thread's CPU time: the model, not the machine's load
              "shielded_p50_ms": round(_ms(guarded, 50), 3), "shielded_p99_ms": round(_ms(guarded, 99), 3),
              "load_average": [round(x, 2) for x in os.getloadavg()],
              "states_from": f"the shielded candidate, every pattern, seeds from {b.eval_seed}"}
    return Check("latency", "pass" if ok else "fail",
                 f"decide p99 {p99:.2f} ms ({'within' if ok else 'over'} the {b.latency_p99_ms:g} ms budget; "
                 f"p50 {detail['p50_ms']:.2f} ms, CPU-time p99 {detail['cpu_p99_ms']:.2f} ms, {len(raw)} real states)",
                 detail=detail)


def check_parity(c: Candidate, b: Budget) -> Check:
    run = c.manifest.get("training_run") or {}
    ckpt = run.get("checkpoint")
    if not ckpt:
        return Check("onnx-parity", "n/a", "no checkpoint registered with this version "
                     "(`liftshield registry add MODEL.onnx --checkpoint RUN/checkpoint.pt`)")
    path = Path(ckpt)
    if not path.is_file():
        return Check("onnx-parity", "fail", f"the registered checkpoint {path} is gone")
    from .registry import sha256_bytes

    if sha256_bytes(path.read_bytes()) != run.get("checkpoint_sha256"):
        return Check("onnx-parity", "fail", f"{path} changed since it was registered (sha256 differs)")
    if find_spec("torch") is None:
        return Check("onnx-parity", "skipped", "torch is not installed here (a site install); "
                     "run the gate where `.[train]` is installed to compare with the checkpoint")
    import torch

    from ..sim.observation import Observer
    from ..training.checkpoint import load, load_net

    data = load(path)
    net = load_net(data, path, c.manifest.get("training_run", {}).get("weights") or "best")
    policy = OnnxPolicy(c.path, c.config)
    observer = Observer(c.config, policy.version)
    obs = []
    for states in recorded_states(c.config, ETDDispatcher(c.config), b.parity_states, b.eval_seed):
        observer.reset()
        obs += [observer.observe(s) for s in states]
    x = np.stack(obs).astype(np.float32)
    with torch.no_grad():
        q_torch = net(torch.from_numpy(x)).numpy()
    q_onnx = policy.q_values(x)
    diff = np.abs(q_onnx - q_torch)
    tol = 1e-5 + 1e-5 * np.abs(q_torch)  # float32 ulp at |Q| ~ 100 is 7.6e-6 (tests/test_export.py)
    agree = float((q_onnx.argmax(axis=2) == q_torch.argmax(axis=2)).mean())
    ok = bool((diff <= tol).all()) and agree == 1.0
    detail = {"observations": len(x), "max_abs_diff": float(diff.max()), "argmax_agreement": agree,
              "tolerance": "1e-5 absolute + 1e-5 relative", "checkpoint": str(path)}
    return Check("onnx-parity", "pass" if ok else "fail",
                 f"max |dQ| {diff.max():.2e} on {len(x)} simulator observations, argmax agreement "
                 f"{100 * agree:.2f}%", detail=detail)


def check_evaluation(c: Candidate, b: Budget) -> Check:
    seeds = list(range(b.eval_seed, b.eval_seed + b.eval_seeds))
    config = c.config
    baselines = {"etd": shielded(make_policy("etd", config), config)}
    note = None
    if c.champion is None:
        note = "no champion yet: compared with ETD only"
    elif c.champion_sha256 == c.sha256:
        note = f"the champion (v{c.champion}) is this very file: compared with ETD only"
    else:
        baselines[f"champion v{c.champion}"] = shielded(make_policy(str(c.champion_path), config), config)
    candidate = shielded(make_policy(str(c.path), config), config)
    rows, worst, violations, predicted = [], None, 0, {}
    for pattern in PATTERNS:
        calls: list[float] = []  # the call waits the live rollback monitor compares with
        cand = evaluate(config, pattern, seeds, lambda: RecordingCallWaits(candidate(), calls))
        predicted[pattern] = {"call_wait_p95_s": round(p95(calls), 2), "calls": len(calls),
                              "p95_wait_s": round(float(cand.get("p95_wait_s", 0.0)), 2),
                              "avg_wait_s": round(cand["avg_wait_s"], 3)}
        violations += cand["violations_total"]
        for name, make in baselines.items():
            base = evaluate(config, pattern, seeds, make)
            diff, half = paired_difference(cand["episode_avg_wait_s"], base["episode_avg_wait_s"])
            limit = b.margin_pct / 100.0 * base["avg_wait_s"]
            row = {"pattern": pattern, "baseline": name, "candidate_wait_s": round(cand["avg_wait_s"], 3),
                   "baseline_wait_s": round(base["avg_wait_s"], 3), "paired_diff_s": round(diff, 3),
                   "ci95_s": round(half, 3), "limit_s": round(limit, 3), "ok": diff + half <= limit,
                   "candidate_violations": cand["violations_total"],
                   "candidate_served": cand["served_total"], "baseline_served": base["served_total"]}
            rows.append(row)
            # the row nearest to (or furthest past) its limit is the figure to quote
            if worst is None or (diff + half - limit) > (worst["paired_diff_s"] + worst["ci95_s"] - worst["limit_s"]):
                worst = row
    bad = [r for r in rows if not r["ok"]]
    ok = not bad and violations == 0
    show = bad[0] if bad else worst
    figure = (f"{show['pattern']} vs {show['baseline']}: {show['paired_diff_s']:+.2f} ± {show['ci95_s']:.2f} s "
              f"(limit +{show['limit_s']:.2f} s = {b.margin_pct:g}% of {show['baseline_wait_s']:.2f} s)")
    if bad:
        figure = f"{len(bad)} of {len(rows)} comparisons regress; " + figure
    else:
        figure = f"no regression in {len(rows)} comparisons; tightest " + figure
    if violations:
        figure = f"{violations} passengers over 120 s (shield on); " + figure
    detail = {"seeds": f"{seeds[0]}..{seeds[-1]}", "episodes_per_pattern": len(seeds), "shield": "on",
              "rule": "refuse when paired mean difference (candidate - baseline) + its 95% half-width "
                      "exceeds margin_pct of the baseline's average wait, or any wait exceeds 120 s",
              "note": note, "rows": rows, "violations_total": violations,
              # What this candidate's waits are on these seeds, per pattern: the live rollback
              # monitor's reference once it is champion (deploy/monitors.py, call waits).
              "predicted": predicted}
    return Check("paired-evaluation", "pass" if ok else "fail", figure, detail=detail)


def check_suite(c: Candidate, b: Budget) -> Check:
    if not SUITE.is_file():
        return Check("safety-suite", "unavailable", f"{SUITE} is not here: the suite needs a source checkout")
    missing = [m for m in ("pytest", "hypothesis") if find_spec(m) is None]
    if missing:
        return Check("safety-suite", "unavailable", f"{', '.join(missing)} not installed (pip install .[dev])")
    if (c.config.n_floors, c.config.n_elevators) != (BuildingConfig().n_floors, BuildingConfig().n_elevators):
        return Check("safety-suite", "unavailable", f"the suite drives the default building only; the candidate "
                     f"is for {c.config.n_floors}x{c.config.n_elevators}")
    with tempfile.TemporaryDirectory(prefix="liftshield-gate-") as tmp:
        report = Path(tmp) / "suite.xml"
        env = {**os.environ, CANDIDATE_ENV: str(c.path),
               "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
        cmd = [sys.executable, "-m", "pytest", str(SUITE), f"--hypothesis-profile={b.suite_profile}",
               "-q", "-p", "no:cacheprovider", f"--junitxml={report}"]
        try:
            proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                                  timeout=b.suite_timeout_s)
        except subprocess.TimeoutExpired:
            return Check("safety-suite", "fail", f"did not finish within {b.suite_timeout_s:.0f} s")
        counts, failures, ran_candidate = _junit(report)
    last = (proc.stdout.strip().splitlines() or ["(no output)"])[-1][:200]
    detail = {"command": " ".join(cmd[1:]).replace(str(REPO) + "/", ""), "profile": b.suite_profile,
              "exit_code": proc.returncode, **counts, "failures": failures[:10], "summary": last}
    if counts["tests"] == 0:
        return Check("safety-suite", "fail", f"ran no test (exit {proc.returncode}: {last})", detail=detail)
    if not ran_candidate:
        return Check("safety-suite", "fail", f"the suite did not run the candidate ({CANDIDATE_TEST} did not "
                     f"pass: does tests/test_shield_suite.py read {CANDIDATE_ENV}?)", detail=detail)
    ok = proc.returncode == 0 and counts["failures"] == 0 and counts["errors"] == 0
    figure = (f"{counts['passed']} passed, {counts['failures']} failed, {counts['errors']} errors "
              f"({b.suite_profile} profile)")
    if failures:
        figure += f"; first failure: {failures[0]}"
    return Check("safety-suite", "pass" if ok else "fail", figure, detail=detail)


def _junit(path: Path) -> tuple[dict, list[str], bool]:
    counts = {"tests": 0, "passed": 0, "failures": 0, "errors": 0, "skipped": 0}
    failures, ran_candidate = [], False
    if not path.is_file():
        return counts, failures, ran_candidate
    for case in ET.parse(path).getroot().iter("testcase"):
        counts["tests"] += 1
        kinds = {child.tag for child in case}
        if "failure" in kinds or "error" in kinds:
            counts["failures" if "failure" in kinds else "errors"] += 1
            msg = next(iter(ch.get("message") or "" for ch in case if ch.tag in ("failure", "error")))
            failures.append(f"{case.get('name')}: {msg.splitlines()[0][:160] if msg else '?'}")
        elif "skipped" in kinds:
            counts["skipped"] += 1
        else:
            counts["passed"] += 1
            ran_candidate |= case.get("name") == CANDIDATE_TEST
    return counts, failures, ran_candidate


def check_falsifier(c: Candidate, b: Budget) -> Check:
    if find_spec("liftshield.falsify") is None:
        return Check("falsifier", "unavailable", "liftshield.falsify is not in this build "
                     "(`liftshield falsify` comes with the falsifier branch): the check did not run")
    base = [sys.executable, "-m", "liftshield.cli", "falsify"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
    with tempfile.TemporaryDirectory(prefix="liftshield-falsify-") as tmp:
        cmd = [*base, "--budget-episodes", str(b.falsify_episodes), "--budget-s", str(b.falsify_seconds),
               "--n-floors", str(c.config.n_floors), "--n-elevators", str(c.config.n_elevators),
               "--out", tmp, "--policy", str(c.path)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env,
                                  timeout=b.falsify_seconds * 2 + 120)
        except subprocess.TimeoutExpired:
            return Check("falsifier", "fail", f"did not finish within twice its {b.falsify_seconds:.0f} s budget")
        cases = sorted(p.name for p in Path(tmp).glob("*.json"))
    scope = "the candidate as the policy"  # the only one run, shielded, over drawn arrivals
    detail = {"command": " ".join(cmd[3:]).replace(tmp, "CASES"), "scope": scope, "exit_code": proc.returncode,
              "report": proc.stdout[-4000:], "case_files": cases[:50]}
    if proc.returncode != 0:
        err = (proc.stderr.strip().splitlines() or ["(no message)"])[-1][:200]
        return Check("falsifier", "unavailable", f"`liftshield falsify` exited {proc.returncode}: {err}", detail=detail)
    # "10x3: 200 episodes (seeds 500000000..500000199) in 16 s, worst wait 100 s": one line a shape
    episodes = sum(int(n) for n in re.findall(r"^\S+: (\d+) episodes\b", proc.stdout, re.M))
    worst = [float(w) for w in re.findall(r"worst wait (\d+(?:\.\d+)?) s", proc.stdout)]
    if episodes == 0:
        return Check("falsifier", "fail", "the falsifier reported no episode run", detail=detail)
    detail.update(episodes=episodes, worst_wait_s=max(worst) if worst else None, counterexamples=len(cases))
    figure = (f"{len(cases)} counterexamples in {episodes} episodes, worst wait "
              f"{max(worst) if worst else float('nan'):.0f} s ({scope.split(' (')[0]})")
    return Check("falsifier", "pass" if not cases else "fail", figure, detail=detail)


# -- evidence ---------------------------------------------------------------------------------

CHECKS = [("latency", check_latency), ("onnx-parity", check_parity), ("paired-evaluation", check_evaluation),
          ("safety-suite", check_suite), ("falsifier", check_falsifier)]


def evidence(c: Candidate, budget: Budget, checks: list[Check], building: str | None, verdict: str,
             promoted: bool, override: dict | None, when: str, who: str, command: str) -> dict:
    return {
        "format": "liftshield-gate-evidence", "format_version": 1, "time": when, "user": who,
        "command": command, "version": c.version, "sha256": c.sha256,
        "building": building, "scope": "building " + building if building else "site",
        "building_shape": f"{c.config.n_floors}x{c.config.n_elevators}",
        "champion_before": c.champion, "verdict": verdict, "promoted": promoted,
        "failed": [ch.name for ch in checks if ch.status in ("fail", "unavailable")],
        "not_run": [ch.name for ch in checks if ch.status == "not run"], "override": override,
        "budget": asdict(budget), "checks": [asdict(ch) for ch in checks],
    }


def markdown(ev: dict) -> str:
    lines = [f"# Promotion gate: version {ev['version']} ({ev['scope']})", "",
             f"- when: {ev['time']}, by {ev['user']}: `{ev['command']}`",
             f"- model sha256 `{ev['sha256']}`, building shape {ev['building_shape']}",
             f"- champion before: {'v' + str(ev['champion_before']) if ev['champion_before'] else 'none'}",
             f"- verdict: **{ev['verdict']}**" + (" (promoted to champion)" if ev["promoted"] else " (not promoted)")]
    if ev["override"]:
        o = ev["override"]
        lines.append(f"- OPERATOR OVERRIDE by {o['user']}: {o['reason']} (failed checks: "
                     f"{', '.join(ev['failed']) or 'none'})")
    b = ev["budget"]
    lines += ["", f"Budget: suite profile `{b['suite_profile']}`, falsifier {b['falsify_episodes']} episodes / "
              f"{b['falsify_seconds']:g} s, evaluation seeds {b['eval_seed']}..{b['eval_seed'] + b['eval_seeds'] - 1} "
              f"on every pattern (shield on), margin {b['margin_pct']:g}%, latency p99 budget {b['latency_p99_ms']:g} ms.",
              "", "| check | status | figure | s |", "|---|---|---|---|"]
    for ch in ev["checks"]:
        lines.append(f"| {ch['name']} | {ch['status']} | {ch['figure'].replace('|', '/')} | {ch['seconds']:.0f} |")
    rows = next((ch["detail"].get("rows") for ch in ev["checks"] if ch["name"] == "paired-evaluation"), None)
    if rows:
        lines += ["", "Paired evaluation (candidate - baseline, same seeds, shield on):", "",
                  "| pattern | baseline | candidate s | baseline s | diff ± 95% s | limit s | ok |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['pattern']} | {r['baseline']} | {r['candidate_wait_s']:.2f} | {r['baseline_wait_s']:.2f} | "
                  f"{r['paired_diff_s']:+.2f} ± {r['ci95_s']:.2f} | +{r['limit_s']:.2f} | {'yes' if r['ok'] else 'NO'} |"
                  for r in rows]
    return "\n".join(lines) + "\n"


def with_overrides(budget: Budget, **changes) -> Budget:
    return check_budget(replace(budget, **{k: v for k, v in changes.items() if v is not None}))
