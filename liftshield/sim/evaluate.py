"""Run episodes and collect metrics: the one loop behind `liftshield eval`, results and benchmarks.

Every policy meets the same seeds, so the same passengers (arrivals depend on the seed alone).
Evaluation seeds are `seed, seed+1, ...`; training draws its seeds from TRAIN_SEED_BASE upward,
so the two never meet.
"""

from __future__ import annotations

from collections.abc import Callable

from .building import Building
from .config import BuildingConfig
from .dispatch.base import Dispatcher
from .metrics import EpisodeMetrics, aggregate, episode_metrics

TRAIN_SEED_BASE = 1_000_000


def eval_seeds(seed: int, episodes: int) -> list[int]:
    seeds = list(range(seed, seed + episodes))
    if seeds and seeds[-1] >= TRAIN_SEED_BASE:
        raise ValueError(f"evaluation seeds must stay below {TRAIN_SEED_BASE} (training seeds)")
    return seeds


def run_episode(config: BuildingConfig, traffic: str, seed: int, dispatcher: Dispatcher,
                log: dict | None = None, steps: int | None = None) -> tuple[EpisodeMetrics, Building]:
    building = Building(config, traffic, log)
    state = building.reset(seed)
    dispatcher.reset(seed)
    for _ in range(steps or config.episode_steps):
        building.step(dispatcher.decide(state))
        state = building.state()
    stats = getattr(dispatcher, "stats", lambda: {})()
    return episode_metrics(building, **stats), building


def evaluate(config: BuildingConfig, traffic: str, seeds: list[int],
             make_dispatcher: Callable[[], Dispatcher], log: dict | None = None) -> dict:
    dispatcher = make_dispatcher()
    episodes = [run_episode(config, traffic, s, dispatcher, log)[0] for s in seeds]
    return aggregate(episodes)
