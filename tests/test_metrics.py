"""Uncensored metrics: every episode drains past its end, so late waits count in full."""

from __future__ import annotations

import math

from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch import NearestCarDispatcher
from liftshield.sim.dispatch.nearest import nearest_car_targets
from liftshield.sim.evaluate import MAX_DRAIN_S, run_episode

CFG = BuildingConfig()
LATE = {248: [(5, 0)]}  # one passenger at 496 s, floor 5 -> lobby


class IgnoresCalls:
    """Parks every car at the lobby until `release_s`, then serves as nearest-car."""

    def __init__(self, release_s: float = math.inf):
        self.release_s = release_s

    def reset(self, seed: int = 0) -> None:
        pass

    def decide(self, state):
        if state.time_s < self.release_s:
            return [0] * len(state.cars)
        return nearest_car_targets(state)


def test_a_wait_that_crosses_the_episode_end_counts_in_full():
    m, b = run_episode(CFG, "replay", 0, IgnoresCalls(606), log=LATE)
    p = b.passengers[0]
    assert (p.arrival * CFG.step_s, p.board * CFG.step_s) == (496, 624)
    assert m.max_wait_s == 128 and m.violations == 1 and m.starvation == 1
    assert m.censored == 0 and m.drain_steps == b.t - CFG.episode_steps > 0
    # Without the drain the same passenger reads 104 s and no violation: the censored view.
    c, _ = run_episode(CFG, "replay", 0, IgnoresCalls(606), log=LATE, drain=False)
    assert (c.max_wait_s, c.violations, c.censored, c.drain_steps) == (104, 0, 1, 0)


def test_the_drain_is_bounded_and_says_so():
    m, b = run_episode(CFG, "replay", 0, IgnoresCalls(), log=LATE)
    assert m.drain_steps == math.ceil(MAX_DRAIN_S / CFG.step_s) and m.censored == 1
    assert m.max_wait_s == 104 + MAX_DRAIN_S and m.violations == 1


def test_the_drain_adds_no_arrivals_and_served_is_the_episodes_throughput():
    short = CFG.model_copy(update={"episode_steps": 60})
    m, b = run_episode(short, "morning_rush", 3, NearestCarDispatcher(short))
    undrained, ub = run_episode(short, "morning_rush", 3, NearestCarDispatcher(short), drain=False)
    assert m.spawned == undrained.spawned == len(b.passengers)
    assert all(p.arrival < short.episode_steps for p in b.passengers)
    assert all(p.board >= 0 for p in b.passengers) and m.censored == 0
    assert m.served == undrained.served  # delivered by the episode's end, not during the drain
    assert m.max_wait_s >= undrained.max_wait_s and m.avg_wait_s >= undrained.avg_wait_s
