"""Uncensored metrics: every episode drains past its end, so late waits count in full."""

from __future__ import annotations

import math

import numpy as np
import pytest

from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch import NearestCarDispatcher
from liftshield.sim.dispatch.nearest import nearest_car_targets
from liftshield.sim.evaluate import MAX_DRAIN_S, run_episode
from liftshield.sim.metrics import ci95, t_central, t_quantile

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


# Two-sided 95% quantiles of Student's t, from the regularized incomplete beta function at 40
# digits (mpmath: 1 - betainc(df/2, 1/2, 0, df/(df+t^2)) = 0.95 solved by findroot).
T95 = {1: 12.706204736174704646, 2: 4.3026527297494638523, 3: 3.1824463052837095927,
       4: 2.7764451051977943578, 5: 2.5705818356363155147, 9: 2.2621571627982055426,
       10: 2.2281388519862747484, 11: 2.2009851600916398679, 14: 2.1447866879178038287,
       20: 2.0859634472658648427, 29: 2.0452296421327042982, 30: 2.04227245630123831,
       49: 2.0095752371292396723, 100: 1.9839715185235522866, 1000: 1.962339080826408485}


@pytest.mark.parametrize("df,t", T95.items())
def test_t_quantile_is_exact(df, t):
    assert t_quantile(0.95, df) == pytest.approx(t, rel=1e-12)
    assert t_central(t, df) == pytest.approx(0.95, abs=1e-13)


def test_t_central_against_the_density():
    # An independent route: integrate the t density numerically (Simpson, fine grid).
    for df in (1, 2, 7, 12, 40):
        x = np.linspace(0.0, 2.5, 20001)
        c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)
        pdf = c * (1 + x * x / df) ** (-(df + 1) / 2)
        h = x[1] - x[0]
        integral = h / 3 * (pdf[0] + pdf[-1] + 4 * pdf[1:-1:2].sum() + 2 * pdf[2:-1:2].sum())
        assert t_central(2.5, df) == pytest.approx(2 * integral, abs=1e-12)
    assert t_quantile(0.95, 10**5) == pytest.approx(1.959963984540054, abs=5e-5)  # -> normal


def test_ci95_uses_the_exact_t_for_every_n():
    # Before: a lookup table with gaps; n = 12 took n = 15's 2.14 instead of 2.2010.
    values = [10.0, 12.0, 11.0, 14.0, 9.0, 13.0, 10.5, 12.5, 11.5, 9.5, 13.5, 12.0]
    se = np.std(values, ddof=1) / math.sqrt(len(values))
    assert ci95(values) == pytest.approx(T95[11] * se, rel=1e-12)
    assert ci95([3.0]) == 0.0
    with pytest.raises(ValueError):
        t_quantile(1.0, 5)


def test_a_trip_is_never_shorter_than_its_wait():
    # Before: "to dest" covered delivered passengers only: a policy that delivers nobody read short.
    from liftshield.shield.adversaries import ADVERSARIES

    for make in (ADVERSARIES["always_top"], NearestCarDispatcher):
        m, _ = run_episode(CFG, "morning_rush", 2, make(CFG))
        assert m.time_to_destination_s >= m.avg_wait_s


def test_the_shield_keeps_deciding_during_the_drain():
    # A call at 590 s that the policy ignores: the shield serves it after the episode's end.
    from liftshield.shield import ShieldedDispatcher

    shielded = ShieldedDispatcher(IgnoresCalls(), CFG)
    m, b = run_episode(CFG, "replay", 0, shielded, log={295: [(5, 0)]})
    p = b.passengers[0]
    assert p.board >= CFG.episode_steps and p.alight > p.board  # boarded and delivered in the drain
    assert m.max_wait_s < 120 and m.violations == 0 and m.interventions > 0 and m.censored == 0
    assert m.drain_steps == p.alight + 1 - CFG.episode_steps and m.undelivered == 0


def test_a_ride_runs_from_boarding_to_alighting_and_counts_a_rider_still_aboard():
    """`passenger_rides`: each boarded passenger's ride (the sweep's carried-away count reads it);
    one still aboard at the end counts with the ride so far, one never boarded not at all."""
    from liftshield.sim.building import Building
    from liftshield.sim.metrics import passenger_rides, passenger_waits

    b = Building(CFG, "evening_rush")
    state = b.reset(3)
    for _ in range(90):  # stopped mid-episode: some wait, some ride, some have arrived
        b.step(nearest_car_targets(state))
        state = b.state()
    rides, boarded = passenger_rides(b), [p for p in b.passengers if p.board >= 0]
    assert len(rides) == len(boarded) < len(b.passengers)
    assert (rides > 0).all()
    aboard = [i for i, p in enumerate(boarded) if p.alight < 0 and p.left < 0]
    assert aboard and all(rides[i] == (b.t - boarded[i].board) * CFG.step_s for i in aboard)
    done = next(i for i, p in enumerate(boarded) if p.alight >= 0)
    assert rides[done] == (boarded[done].alight - boarded[done].board) * CFG.step_s
    assert len(passenger_waits(b)) == len(b.passengers)
