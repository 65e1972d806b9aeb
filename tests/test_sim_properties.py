"""Hypothesis properties of the simulator over random buildings, seeds and action sequences."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from liftshield.sim.building import Building
from liftshield.sim.config import PATTERNS, make_config


@st.composite
def buildings(draw):
    cfg = make_config({
        "n_floors": draw(st.integers(2, 12)),
        "n_elevators": draw(st.integers(1, 4)),
        "capacity": draw(st.integers(1, 8)),
        "dwell_steps": draw(st.integers(0, 2)),
        "speed_floors_per_step": draw(st.sampled_from([0.25, 0.5, 1.0])),
        "episode_steps": 80,
        "traffic": {p: draw(st.floats(0.0, 1.5)) for p in PATTERNS},
    })
    return Building(cfg, draw(st.sampled_from([*PATTERNS, "day"])))


def action_sequences(n_steps: int = 80):
    return st.lists(st.lists(st.integers(0, 1000), min_size=4, max_size=4),
                    min_size=n_steps, max_size=n_steps)


def targets(building: Building, raw: list[int]) -> list[int]:
    nf = building.config.n_floors
    return [r % nf for r in raw[: building.config.n_elevators]]


def run(building: Building, seed: int, actions) -> list:
    states = [building.reset(seed)]
    for raw in actions:
        building.step(targets(building, raw))
        states.append(building.state())
    return states


@given(buildings(), st.integers(0, 10_000), action_sequences())
def test_invariants_every_step(building, seed, actions):
    cfg = building.config
    prev = building.reset(seed)
    ids_seen: set[int] = set()
    for raw in actions:
        building.step(targets(building, raw))
        s = building.state()
        c = building.counts()
        # Conservation: spawned = waiting + riding + delivered, nobody in two places.
        assert c["spawned"] == c["waiting"] + c["riding"] + c["delivered"]
        places = [p.pid for f in building.queues for q in f.values() for p in q]
        places += [p.pid for car in building.cars for p in car.riders]
        assert len(places) == len(set(places))
        ids = {p.pid for p in building.passengers}
        assert ids_seen <= ids
        ids_seen = ids
        for a, b in zip(prev.cars, s.cars):
            assert 0 <= b.position <= cfg.n_floors - 1
            assert b.load <= cfg.capacity
            assert abs(b.position - a.position) <= cfg.speed_floors_per_step + 1e-9
        assert all(w >= 0 for w in s.wait_up + s.wait_down)
        assert sum(s.waiting) == c["waiting"]
        for car in building.cars:  # riders travel the way they boarded, toward a real floor
            assert all(0 <= p.dest < cfg.n_floors and p.board >= p.arrival for p in car.riders)
        prev = s


@given(buildings(), st.integers(0, 10_000), action_sequences(40))
def test_same_seed_same_actions_same_trajectory(building, seed, actions):
    first = run(building, seed, actions)
    second = run(building, seed, actions)
    assert first == second


@given(buildings(), st.integers(0, 10_000), action_sequences(40), action_sequences(40))
def test_arrivals_do_not_depend_on_actions(building, seed, a, b):
    def arrivals(actions):
        run(building, seed, actions)
        return [(p.origin, p.dest, p.arrival) for p in building.passengers]

    assert arrivals(a) == arrivals(b)


def test_bad_targets_change_nothing_so_a_retry_adds_no_passengers():
    # Before: step() added the step's arrivals, then refused the targets; a caller that caught
    # the error and retried got that step's passengers twice (147 spawned instead of 140).
    from liftshield.sim.config import BuildingConfig

    cfg = BuildingConfig()
    clean, retried = Building(cfg, "morning_rush"), Building(cfg, "morning_rush")
    clean.reset(5), retried.reset(5)
    for t in range(cfg.episode_steps):
        target = [t % 10, 3, 7]
        clean.step(target)
        for bad in ([10, 3, 7], [0.5, 3, 7], [0, 3]):
            try:
                retried.step(bad)
            except ValueError:
                pass
        retried.step(target)
    assert retried.t == clean.t == cfg.episode_steps
    assert len(retried.passengers) == len(clean.passengers) > 100
    assert retried.state() == clean.state()
