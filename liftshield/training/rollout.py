"""A rollout-improved ETD teacher: one step of policy improvement over ETD.

`RolloutETD` is a *privileged* dispatcher for training only (never deployed): it reads the true
`Building` (the passenger queues and riders, not just the snapshot) so it can simulate ahead.
It never reads the true future: each simulated future draws its own arrivals from the traffic
pattern's distribution with an RNG of its own (`default_rng([ROLLOUT_TAG, teacher seed, step,
m])`), a stream disjoint from the building's (`default_rng([seed, chunk])`).

At a decision step (the lit hall calls, ETD's targets or the set of empty cars changed):

1. ETD (an instance fed the same snapshot stream as the episode) gives the base targets.
2. For each empty car without a commitment, a few alternative targets: the floors of the oldest
   and the nearest lit hall calls that are not ETD's target for it, and staying where it is.
   A deviation holds that car at the candidate (until it arrives, or `stay_steps` for staying),
   the other cars follow ETD, then ETD drives all.
3. The base and every deviation are simulated `horizon` steps on clones of the building under
   the same `futures` sampled arrival streams (common random numbers: the comparison is paired).
   Cost = sum over the steps of the passengers waiting = total wait accrued (what average wait
   measures), clipped at the episode's end.
4. The cheapest deviation is taken if it beats the base by more than `margin` (passenger-steps,
   mean over futures); the car then keeps that commitment in the real building as simulated.
   Otherwise ETD's targets.

Commitments in force are part of the base policy of later rollouts, so what is simulated is what
is done. With `max_candidates=0` (or `horizon=0`) the teacher is ETD exactly.

Measure against ETD on tuning seeds (never the evaluation seeds 0..49, never training seeds):

    python -m liftshield.training.rollout --seed 500 --episodes 10 --traffic all

Measured (shared 2-core machine). Settings were chosen on seeds 500..509 (H=30/M=2/margin 2,
H=40/M=4/margin 4, H=60/M=4/margin 4); the defaults (H=40, M=4, margin 4) were then confirmed on
seeds 510..539 (`--seed 510 --episodes 30`), average wait s, paired teacher - ETD with 95% CI:
morning 14.86 -> 13.49 (-1.37 +- 0.83), evening 16.42 -> 15.00 (-1.42 +- 0.78), lunch
11.34 -> 10.74 (-0.60 +- 0.52), quiet 7.64 -> 7.33 (-0.31 +- 0.39, not significant);
11-52 ms per step (rollouts on ~21-27% of the steps). On seeds 540..549 the same direction
(-1.52, -1.69, -0.53, -0.23 s, each CI crossing 0 at 10 episodes), p95 wait and time to destination
a little lower, no violations, but the worst wait can rise (evening: 120 s against ETD's 86 s):
the cost is the mean wait only, it does not protect the tail (the shield's job).

The teacher knows the traffic pattern in force (its distribution, as the simulator's config
states it), not the arrivals drawn from it. Building copies: `clone_building` takes ~0.025 ms
against ~1.6 ms for `copy.deepcopy`; an ETD decision (~0.3 ms under load) dominates a rollout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..sim.building import Building
from ..sim.config import PATTERNS, BuildingConfig
from ..sim.dispatch.etd import ETDDispatcher
from ..sim.evaluate import run_episode
from ..sim.metrics import ci95, episode_metrics, paired_difference
from ..sim.state import DOWN, UP, BuildingState
from ..sim.traffic import _pairs

ROLLOUT_TAG = 0x0F17_5EED  # first word of every rollout RNG seed: disjoint from the building's
EVAL_SEEDS = range(0, 50)


# -- cloning ----------------------------------------------------------------------------------
class _Future:
    """Arrivals of a sampled future: future[h] at step t0 + h, none after."""

    def __init__(self, future: list[list[tuple[int, int]]], t0: int):
        self.future, self.t0 = future, t0

    def arrivals(self, step: int) -> list[tuple[int, int]]:
        h = step - self.t0
        return self.future[h] if 0 <= h < len(self.future) else []


def clone_building(b: Building, future: list[list[tuple[int, int]]]) -> Building:
    """A rollout copy of `b` at its current step (`Building.clone`: the real passengers are
    never touched), arrivals from `future[h]` for step `b.t + h`, none after."""
    return b.clone(_Future(future, b.t))


# -- the teacher ------------------------------------------------------------------------------
class RolloutETD:
    """ETD improved by rollouts (see the module docstring). Privileged: needs the Building."""

    def __init__(self, config: BuildingConfig | None = None, horizon: int = 40, futures: int = 4,
                 margin: float = 4.0, max_candidates: int = 3, stay_steps: int = 4,
                 hold_cap: int | None = None):
        self.config = config or BuildingConfig()
        self.horizon, self.futures, self.margin = horizon, futures, margin
        self.max_candidates, self.stay_steps = max_candidates, stay_steps
        # Longest a commitment to a floor holds: the end-to-end run plus a few steps.
        c = self.config
        self.hold_cap = hold_cap or (c.n_floors * c.ticks_per_floor + 4)
        self.etd = ETDDispatcher(self.config)
        self.reset(0)

    def reset(self, seed: int = 0) -> None:
        self.seed = seed
        self.etd.reset(seed)
        self.commits: dict[int, list[int]] = {}  # car -> [floor, steps left, until_arrival]
        self._sig = None
        self.n_steps = self.n_decisions = self.n_deviations = 0
        self.rollout_s = 0.0

    def stats(self) -> dict:
        return {}  # no shield interventions: the keyword stats of run_episode

    # -- public ---------------------------------------------------------------------------
    def decide(self, state_or_building) -> list[int]:
        if isinstance(state_or_building, Building):
            return self.decide_from(state_or_building)
        raise TypeError("RolloutETD needs the Building (it simulates ahead); a BuildingState "
                        "is not enough: call decide_from(building)")

    def decide_from(self, building: Building) -> list[int]:
        state = building.state()
        base = self.etd.decide(state)
        self.n_steps += 1
        _expire(self.commits, building)
        sig = (state.hall_up, state.hall_down, tuple(base),
               tuple(c.load == 0 for c in state.cars))
        if sig != self._sig and self.horizon > 0 and self.max_candidates > 0:
            t0 = time.perf_counter()
            self._improve(building, state, base)
            self.rollout_s += time.perf_counter() - t0
        self._sig = sig
        return _apply(base, self.commits)

    # -- rollouts ---------------------------------------------------------------------------
    def _candidates(self, state: BuildingState, base: list[int]) -> list[tuple[int, list[int]]]:
        calls = state.hall_calls()  # oldest first
        floors = list(dict.fromkeys(f for f, _d, _w in calls))
        out = []
        for i, car in enumerate(state.cars):
            if car.load or i in self.commits:
                continue
            mine: list[list[int]] = []
            near = sorted(floors, key=lambda f: (abs(f - car.position), f))
            for f in floors[:2] + near[:2]:
                if f != base[i] and all(m[0] != f for m in mine):
                    mine.append([f, self.hold_cap, 1])
            if car.at_floor and int(car.position) != base[i]:
                mine.append([int(car.position), self.stay_steps, 0])
            out += [(i, m) for m in mine[:self.max_candidates]]
        return out

    def _sample_futures(self, building: Building, h: int) -> list[list[list[tuple[int, int]]]]:
        c, t = self.config, building.t
        if building.traffic is not None and building.traffic._log is None:
            pats = [building.traffic.pattern_at(s) for s in range(t, t + h)]
        else:  # a replayed log: the pattern the snapshot stream suggests
            pats = [self.etd.context.pattern()] * h
        out = []
        for m in range(self.futures):
            rng = np.random.default_rng([ROLLOUT_TAG, self.seed, t, m])
            counts = rng.poisson([c.traffic.rate(p) for p in pats]).tolist()
            pools = {p: iter(_pairs(rng, p, sum(n for q, n in zip(pats, counts) if q == p),
                                    c.n_floors)) for p in dict.fromkeys(pats)}
            out.append([[next(pools[p]) for _ in range(n)] for p, n in zip(pats, counts)])
        return out

    def _rollout(self, building: Building, future, first: list[int], commits: dict, h: int) -> int:
        sim = clone_building(building, future)
        etd = self.etd.clone()
        commits = {i: list(v) for i, v in commits.items()}
        waiting, cost = building.waiting_count(), 0
        targets = _apply(first, commits)
        for k in range(h):
            if k:
                targets = _apply(etd.decide(sim.scratch_state()), commits)
            _d, boarded, _f = sim.advance(targets)
            waiting += len(future[k]) - boarded
            cost += waiting
            _expire(commits, sim)
        return cost

    def _improve(self, building: Building, state: BuildingState, base: list[int]) -> None:
        cands = self._candidates(state, base)
        if not cands:
            return
        self.n_decisions += 1
        h = min(self.horizon, self.config.episode_steps - building.t)
        if h <= 0:
            return
        futures = self._sample_futures(building, h)
        base_cost = np.mean([self._rollout(building, f, base, self.commits, h) for f in futures])
        best, best_cost = None, base_cost - self.margin
        for i, commit in cands:
            trial = dict(self.commits)
            trial[i] = commit
            cost = 0.0
            for f in futures:
                cost += self._rollout(building, f, base, trial, h)
                # Prune: costs are >= 0, so this one can no longer beat the best so far.
                if cost >= best_cost * len(futures):
                    break
            cost /= len(futures)
            if cost < best_cost:
                best, best_cost = (i, commit), cost
        if best is not None:
            self.commits[best[0]] = list(best[1])
            self.n_deviations += 1


def _apply(base: list[int], commits: dict) -> list[int]:
    if not commits:
        return base
    out = list(base)
    for i, (f, _left, _arr) in commits.items():
        out[i] = f
    return out


def _expire(commits: dict, b: Building) -> None:
    """Drop commitments whose car has reached the floor (arrival ones) or whose time is up;
    count down the rest. Called once per step, before deciding."""
    if not commits:
        return
    tpf = b.tpf
    for i in list(commits):
        c = commits[i]
        if c[2] and b.cars[i].tick == c[0] * tpf and b.cars[i].target == c[0] * tpf:
            del commits[i]
            continue
        c[1] -= 1
        if c[1] < 0:
            del commits[i]


# -- measurement ------------------------------------------------------------------------------
def run_teacher_episode(config: BuildingConfig, traffic: str, seed: int, teacher: RolloutETD,
                        steps: int | None = None, record: list | None = None):
    """The evaluation loop of sim/evaluate.py, handing the teacher the building itself; `record`
    collects the targets of every step."""
    building = Building(config, traffic)
    building.reset(seed)
    teacher.reset(seed)
    for _ in range(steps or config.episode_steps):
        targets = teacher.decide_from(building)
        if record is not None:
            record.append(list(targets))
        building.step(targets)
    return episode_metrics(building), building


def measure(config: BuildingConfig, patterns: list[str], seeds: list[int], out=sys.stdout,
            **teacher_kw) -> list[dict]:
    rows = []
    for pattern in patterns:
        etd_w, tea_w, ms, frac, dev = [], [], [], [], []
        extra = {k: [] for k in ("etd_p95", "teacher_p95", "etd_max", "teacher_max", "etd_ttd",
                                 "teacher_ttd", "etd_viol", "teacher_viol")}
        for seed in seeds:
            e, _ = run_episode(config, pattern, seed, ETDDispatcher(config), drain=False)  # as the teacher
            teacher = RolloutETD(config, **teacher_kw)
            t0 = time.perf_counter()
            m, _ = run_teacher_episode(config, pattern, seed, teacher)
            wall = time.perf_counter() - t0
            etd_w.append(e.avg_wait_s)
            tea_w.append(m.avg_wait_s)
            ms.append(1000 * wall / teacher.n_steps)
            frac.append(teacher.n_decisions / teacher.n_steps)
            dev.append(teacher.n_deviations)
            for who, x in (("etd", e), ("teacher", m)):
                extra[who + "_p95"].append(x.p95_wait_s)
                extra[who + "_max"].append(x.max_wait_s)
                extra[who + "_ttd"].append(x.time_to_destination_s)
                extra[who + "_viol"].append(x.violations)
            print(f"  {pattern} seed {seed}: ETD {e.avg_wait_s:.2f} s, teacher {m.avg_wait_s:.2f} s"
                  f" ({m.avg_wait_s - e.avg_wait_s:+.2f}), {ms[-1]:.1f} ms/step,"
                  f" {teacher.n_deviations} deviations", file=sys.stderr, flush=True)
        d, ci = paired_difference(tea_w, etd_w)
        rows.append({"pattern": pattern, "episodes": len(seeds), "seeds": f"{seeds[0]}..{seeds[-1]}",
                     "etd": float(np.mean(etd_w)), "etd_ci": ci95(etd_w),
                     "teacher": float(np.mean(tea_w)), "teacher_ci": ci95(tea_w),
                     "diff": d, "diff_ci": ci, "ms_per_step": float(np.mean(ms)),
                     "decision_frac": float(np.mean(frac)), "deviations": float(np.mean(dev)),
                     "p95": (float(np.mean(extra["etd_p95"])), float(np.mean(extra["teacher_p95"]))),
                     "max": (float(max(extra["etd_max"])), float(max(extra["teacher_max"]))),
                     "ttd": (float(np.mean(extra["etd_ttd"])), float(np.mean(extra["teacher_ttd"]))),
                     "violations": (int(sum(extra["etd_viol"])), int(sum(extra["teacher_viol"]))),
                     "episode_etd_s": etd_w, "episode_teacher_s": tea_w, "episode_ms_per_step": ms})
    print(f"\nRolloutETD {teacher_kw} vs ETD, average wait s (paired on the same seeds)\n", file=out)
    print("| pattern | episodes | seeds | ETD | teacher | teacher - ETD (95% CI) | ms/step |"
          " rollout steps | deviations/episode |", file=out)
    print("|---|---|---|---|---|---|---|---|---|", file=out)
    for r in rows:
        print(f"| {r['pattern']} | {r['episodes']} | {r['seeds']} | {r['etd']:.2f} ± {r['etd_ci']:.2f}"
              f" | {r['teacher']:.2f} ± {r['teacher_ci']:.2f} | {r['diff']:+.2f} ± {r['diff_ci']:.2f}"
              f" | {r['ms_per_step']:.1f} | {100 * r['decision_frac']:.0f}% | {r['deviations']:.1f} |",
              file=out)
    print("\nOther figures, ETD / teacher: mean p95 wait s, worst max wait s, mean time to "
          "destination s, violations (>120 s) in all episodes\n", file=out)
    print("| pattern | p95 wait | max wait | time to destination | violations |", file=out)
    print("|---|---|---|---|---|", file=out)
    for r in rows:
        print(f"| {r['pattern']} | {r['p95'][0]:.1f} / {r['p95'][1]:.1f} | {r['max'][0]:.0f} / "
              f"{r['max'][1]:.0f} | {r['ttd'][0]:.1f} / {r['ttd'][1]:.1f} | {r['violations'][0]} / "
              f"{r['violations'][1]} |", file=out)
    out.flush()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m liftshield.training.rollout",
                                 description="RolloutETD teacher against ETD, paired on tuning seeds")
    ap.add_argument("--seed", type=int, default=500)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--traffic", default="all", help="a pattern, a comma list, or all")
    ap.add_argument("--horizon", type=int, default=40)
    ap.add_argument("--futures", type=int, default=4)
    ap.add_argument("--margin", type=float, default=4.0)
    ap.add_argument("--max-candidates", type=int, default=3)
    ap.add_argument("--stay-steps", type=int, default=4)
    ap.add_argument("--json", help="also write the rows (with per-episode waits) to this file")
    a = ap.parse_args(argv)
    seeds = list(range(a.seed, a.seed + a.episodes))
    if any(s in EVAL_SEEDS for s in seeds) or seeds[-1] >= 1_000_000:
        ap.error("tuning seeds must avoid the evaluation seeds 0..49 and the training seeds >= 1,000,000")
    patterns = list(PATTERNS) if a.traffic == "all" else a.traffic.split(",")
    unknown = [p for p in patterns if p not in PATTERNS]
    if unknown:
        ap.error(f"--traffic: unknown pattern {unknown[0]!r} (known: {', '.join(PATTERNS)}, all)")
    kw = dict(horizon=a.horizon, futures=a.futures, margin=a.margin,
              max_candidates=a.max_candidates, stay_steps=a.stay_steps)
    rows = measure(BuildingConfig(), patterns, seeds, **kw)
    if a.json:
        Path(a.json).write_text(json.dumps({"settings": kw, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


# -- demonstrations for the trainer ----------------------------------------------------------
def teacher_actions(job: tuple[str, str, int]) -> list[list[int]]:
    """The teacher's targets for every step of one episode: (building config JSON, traffic, seed).

    A module-level function so a process pool can run it; the trainer replays the actions in its
    own environment (same seed, same actions: the same states), so only the actions travel."""
    from ..sim.config import make_config

    config_json, traffic, seed = job
    config = make_config(json.loads(config_json))
    actions: list[list[int]] = []
    run_teacher_episode(config, traffic, seed, RolloutETD(config), record=actions)
    return actions


def teacher_demonstrations(config: BuildingConfig, jobs: list[tuple[str, int]], workers: int) -> list[list[list[int]]]:
    """teacher_actions for each (traffic, seed), on `workers` processes (the rollouts dominate)."""
    args = [(config.model_dump_json(), traffic, seed) for traffic, seed in jobs]
    if workers <= 1:
        return [teacher_actions(a) for a in args]
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(workers) as pool:
        return pool.map(teacher_actions, args, chunksize=1)
