"""Each dispatcher's defining behaviour, on hand-built snapshots."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch import CollectiveDispatcher, ETDDispatcher, NearestCarDispatcher, RandomDispatcher
from liftshield.sim.evaluate import evaluate
from liftshield.sim.state import DOWN, IDLE, UP, BuildingState, CarState

CFG = BuildingConfig()
NF = CFG.n_floors


def car(pos: float, direction: int = IDLE, calls: tuple[int, ...] = (), load: int | None = None) -> CarState:
    return CarState(pos, direction, False, len(calls) if load is None else load,
                    tuple(f in calls for f in range(NF)))


def snapshot(cars, up=(), down=(), wait=10.0) -> BuildingState:
    return BuildingState(
        step=10, time_s=20.0, step_s=2.0, n_floors=NF, capacity=8, cars=tuple(cars),
        hall_up=tuple(f in up for f in range(NF)), hall_down=tuple(f in down for f in range(NF)),
        wait_up=tuple(wait if f in up else 0.0 for f in range(NF)),
        wait_down=tuple(wait if f in down else 0.0 for f in range(NF)),
        waiting=tuple(int(f in up) + int(f in down) for f in range(NF)),
        registered_up=(0,) * NF, registered_down=(0,) * NF)


def test_random_is_in_range_and_seeded():
    s = snapshot([car(0), car(0), car(0)])
    a, b = RandomDispatcher(CFG), RandomDispatcher(CFG)
    a.reset(3), b.reset(3)
    seq_a = [a.decide(s) for _ in range(50)]
    assert seq_a == [b.decide(s) for _ in range(50)]
    assert all(0 <= t < NF for ts in seq_a for t in ts)
    assert len({tuple(t) for t in seq_a}) > 10


def test_nearest_sends_the_closest_idle_car():
    s = snapshot([car(0), car(6), car(9)], up=[5])
    targets = NearestCarDispatcher(CFG).decide(s)
    assert targets[1] == 5
    assert targets[0] == 0 and targets[2] == 9  # the others stay put


def test_nearest_takes_riders_to_their_nearest_destination_ahead():
    s = snapshot([car(3, UP, calls=(1, 5, 8)), car(0), car(0)])
    assert NearestCarDispatcher(CFG).decide(s)[0] == 5


def test_scan_does_not_reverse_with_riders_ahead():
    # Riding up to 8, a down call at 1 behind: the car keeps going up.
    s = snapshot([car(4, UP, calls=(8,)), car(9), car(9)], down=[1])
    assert CollectiveDispatcher(CFG).decide(s)[0] == 8


def test_scan_reverses_when_nothing_is_ahead():
    s = snapshot([car(6, UP), car(9), car(9)], up=[2])
    assert CollectiveDispatcher(CFG).decide(s)[0] == 2


def test_etd_assigns_one_car_per_call():
    s = snapshot([car(0), car(1), car(2)], up=[7], down=[3])
    etd = ETDDispatcher(CFG)
    etd.decide(s)
    calls = etd.assigned_calls()
    assert set(calls) == {(7, UP), (3, DOWN)}
    assert all(len(cars) == 1 for cars in calls.values())  # one car per call...
    assert calls[(7, UP)] != calls[(3, DOWN)]  # ...and here two different cars
    targets = etd.decide(s)
    assert sorted(targets[cars[0]] for cars in calls.values()) == [3, 7]


def test_etd_leaves_reserved_cars_to_their_driver():
    """`assign(state, reserved)`: the shield's fallback plan at 20 x 5. A car the shield drives
    takes no call, so the call goes to a free car even when the reserved one is nearer."""
    s = snapshot([car(3), car(0), car(9)], up=[4])
    etd = ETDDispatcher(CFG)
    etd.context.update(s)
    assert etd.assign(s)[0] == 4 and etd.assigned_calls() == {(4, UP): [0]}
    targets = etd.assign(s, {0})
    assert etd.assigned_calls()[(4, UP)] != [0] and 4 in targets[1:]


def test_etds_planner_is_a_copy_that_keeps_its_assignments():
    """`planner()`: the backup window's ETD (shield, 20 x 5). It starts from the dispatcher's
    assignments and parks by the pattern it reads now, changes nothing of the dispatcher, and
    keeps each call on its car (a rollout costs each call once, when it is new)."""
    s = snapshot([car(3), car(0), car(9)], up=[4])
    etd = ETDDispatcher(CFG)
    etd.context.update(s)
    etd.assign(s)
    p = etd.planner()
    assert p.assigned == etd.assigned and p.assigned is not etd.assigned
    assert p.context.pattern_index() == etd.context.pattern_index()
    # Car 0 drives off: the plain dispatcher moves the call to the car now nearest, the copy keeps it.
    moved = snapshot([car(8, UP), car(3), car(9)], up=[4])
    assert p.assign(moved)[0] == 4 and p.assigned_calls() == {(4, UP): [0]}
    assert etd.assigned_calls() == {(4, UP): [0]}  # the dispatcher's own are as they were
    assert etd.assign(moved)[1] == 4 and etd.assigned_calls() == {(4, UP): [1]}


def test_etd_sends_a_car_per_carload_to_a_crowd():
    s = snapshot([car(5), car(6), car(7)], up=[0])
    s = BuildingState(**{**{k: getattr(s, k) for k in s.__slots__}, "waiting": (20,) + (0,) * (NF - 1)})
    etd = ETDDispatcher(CFG)
    assert etd.decide(s) == [0, 0, 0]  # 20 people, 8 a car: all three go down


def test_etd_prefers_the_car_already_passing_the_floor():
    # Car 0 is going up through 5 towards its rider's 9; car 1 idles at 2, closer in floors
    # to nothing in particular. The up call at 6 lies on car 0's way: it costs only a stop.
    s = snapshot([car(5.5, UP, calls=(9,)), car(0), car(0)], up=[6])
    etd = ETDDispatcher(CFG)
    etd.decide(s)
    assert etd.assigned_calls()[(6, UP)] == [0]


def test_etd_beats_nearest_and_scan_on_the_rushes():
    seeds = list(range(100, 108))
    for pattern in ("morning_rush", "evening_rush", "lunch_time"):
        waits = {name: evaluate(CFG, pattern, seeds, lambda cls=cls: cls(CFG))["avg_wait_s"]
                 for name, cls in (("nearest", NearestCarDispatcher),
                                   ("scan", CollectiveDispatcher), ("etd", ETDDispatcher))}
        assert waits["etd"] < min(waits["nearest"], waits["scan"]), (pattern, waits)


def test_heuristics_deliver_nearly_everyone():
    b = Building(CFG, "lunch_time")
    for cls in (NearestCarDispatcher, CollectiveDispatcher, ETDDispatcher):
        d = cls(CFG)
        s = b.reset(5)
        d.reset(5)
        while not b.done:
            b.step(d.decide(s))
            s = b.state()
        c = b.counts()
        assert c["delivered"] >= 0.85 * c["spawned"], (cls.__name__, c)


@st.composite
def driven_states(draw):
    """A snapshot reached by driving a random building with random targets."""
    cfg = BuildingConfig(n_floors=draw(st.integers(2, 14)), n_elevators=draw(st.integers(1, 5)),
                         capacity=draw(st.integers(1, 8)), dwell_steps=draw(st.integers(0, 2)))
    b = Building(cfg, draw(st.sampled_from(["morning_rush", "evening_rush", "lunch_time", "quiet"])))
    b.reset(draw(st.integers(0, 10_000)))
    for raw in draw(st.lists(st.lists(st.integers(0, 99), min_size=5, max_size=5), max_size=60)):
        b.step([r % cfg.n_floors for r in raw[:cfg.n_elevators]])
    return cfg, b.state()


@given(driven_states())
def test_every_heuristic_gives_valid_targets_on_any_reachable_state(case):
    cfg, s = case
    for cls in (RandomDispatcher, NearestCarDispatcher, CollectiveDispatcher, ETDDispatcher):
        targets = cls(cfg).decide(s)
        assert len(targets) == cfg.n_elevators
        assert all(type(t) is int and 0 <= t < cfg.n_floors for t in targets), (cls.__name__, targets)
