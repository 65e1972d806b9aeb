"""Run episodes and collect metrics: the one loop behind `liftshield eval`, results and benchmarks.

Every policy meets the same seeds, so the same passengers (arrivals depend on the seed alone).
Evaluation seeds are `seed, seed+1, ...`; training draws its seeds from TRAIN_SEED_BASE upward,
so the two never meet.

Waits are uncensored: after the episode's last step `run_episode` drains the building (no new
arrivals, the dispatcher and its shield keep deciding) until every passenger of the episode has
boarded and been delivered (so trips are complete too), for at most MAX_DRAIN_S. A passenger who arrived at 496 s and boards at 624 s counts
with 128 s, not with the 104 s they had waited when the clock hit 600 s. If the bound is reached,
the passengers still waiting count with their wait so far and `EpisodeMetrics.censored` says
how many (`undelivered`: those whose trip is incomplete, counted with their time so far); each of them has waited at least MAX_DRAIN_S > 120 s, so the violation and starvation
counts are exact even then (only max, p95 and average are lower bounds).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .building import Building
from .config import BuildingConfig
from .dispatch.base import Dispatcher
from .faults import FaultSchedule
from .metrics import VIOLATION_S, EpisodeMetrics, aggregate, episode_metrics

TRAIN_SEED_BASE = 1_000_000
MAX_DRAIN_S = 600.0  # the drain's bound; >= VIOLATION_S keeps the violation count exact
assert MAX_DRAIN_S >= VIOLATION_S


def eval_seeds(seed: int, episodes: int) -> list[int]:
    if seed < 0:
        raise ValueError(f"evaluation seeds must be non-negative, got {seed}")
    seeds = list(range(seed, seed + episodes))
    if seeds and seeds[-1] >= TRAIN_SEED_BASE:
        raise ValueError(f"evaluation seeds must stay below {TRAIN_SEED_BASE} (training seeds)")
    return seeds


def run_episode(config: BuildingConfig, traffic: str, seed: int, dispatcher: Dispatcher,
                log: dict | None = None, steps: int | None = None, drain: bool = True,
                max_drain_s: float = MAX_DRAIN_S, faults: FaultSchedule | None = None
                ) -> tuple[EpisodeMetrics, Building]:
    """One episode of `steps` (default the config's episode_steps) steps, then with `drain` the
    drain described above. Shield statistics cover the drain's decisions too. `faults`: a
    scenario (sim/faults.py); the config's random fault rates apply either way."""
    building = Building(config, traffic, log, faults)
    state = building.reset(seed)
    dispatcher.reset(seed)
    for _ in range(steps or config.episode_steps):
        building.step(dispatcher.decide(state))
        state = building.state()
    drained = drain_building(building, dispatcher.decide, max_drain_s) if drain else 0
    stats = getattr(dispatcher, "stats", lambda: {})()
    return episode_metrics(building, **stats, drain_steps=drained), building


def drain_building(building: Building, decide: Callable, max_drain_s: float = MAX_DRAIN_S) -> int:
    """Close the building to new arrivals and step it with `decide(state)` until nobody waits or
    rides, for at most max_drain_s; return the steps run. For any loop that owns its building."""
    building.traffic.close(building.t)
    limit = math.ceil(max_drain_s / building.config.step_s)
    n = 0
    while n < limit and (c := building.counts())["waiting"] + c["riding"]:
        building.step(decide(building.state()))
        n += 1
    return n


def evaluate(config: BuildingConfig, traffic: str, seeds: list[int],
             make_dispatcher: Callable[[], Dispatcher], log: dict | None = None,
             drain: bool = True, steps: int | None = None, faults: FaultSchedule | None = None,
             judge: Callable[[Building], dict] | None = None) -> dict:
    """Aggregate figures over the seeds; `judge(building)` (a dict of numbers per episode) is
    summed into `<key>_total` (maxed for keys starting with `worst`)."""
    dispatcher = make_dispatcher()
    episodes, judged = [], []
    for s in seeds:
        m, building = run_episode(config, traffic, s, dispatcher, log, steps, drain, faults=faults)
        episodes.append(m)
        if judge is not None:
            judged.append(judge(building))
    out = {**aggregate(episodes), "uncensored": drain}
    for key in (judged[0] if judged else {}):
        vals = [j[key] for j in judged]
        out[key if key.startswith("worst") else key + "_total"] = max(vals) if key.startswith("worst") else sum(vals)
    return out
