"""Session 10's commitment rules at 10 x 3 (docs/shield.md, "Session 10"), each on a snapshot
built for it: a car's stops on one sweep need room at each, a stop for a floor's queue serves that
queue's way, a kept route that turns beyond a call is judged turning at the end of the shaft."""

from __future__ import annotations

from liftshield.shield import Shield
from liftshield.shield.commitments import Commitment, room_along, route_eta
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.state import DOWN, IDLE, UP

CONFIG = BuildingConfig()  # 10 floors, 3 cars, capacity 8


def _state(cars, waiting, t: int = 100):
    """cars: (floor, direction, rider destinations) for each of the 3 cars; waiting:
    (arrival step, floor, direction, destination)."""
    tpf = CONFIG.ticks_per_floor
    b = Building.from_snapshot(CONFIG, t, [(f * tpf, d, 0, False, list(r)) for f, d, r in cars], waiting)
    return b.state()


def test_route_turning_beyond_a_call_is_judged_at_the_end_of_the_shaft():
    """A car at floor 2 sent up to 6 past a down call at 4: as planned it turns at 6; a rider
    boarded on the way out may ride to 9, so the worst case turns there."""
    state = _state([(2, UP, []), (0, IDLE, []), (0, IDLE, [])], [(90, 4, DOWN, 0)])
    tpf = CONFIG.ticks_per_floor
    planned = route_eta(state, CONFIG, 0, 6, 4, DOWN)
    worst = route_eta(state, CONFIG, 0, 6, 4, DOWN, worst=True)
    assert planned == (4 + 2) * tpf
    assert worst == (7 + 5) * tpf
    assert route_eta(state, CONFIG, 0, 6, 4, UP, worst=True) == 2 * tpf  # a straight run: no turn


def test_stops_on_one_sweep_need_room_at_each():
    """A car with 5 riders for floor 0 sweeping down through stops at 6, 4 and 2: the 4 waiting
    at 6 fill it before 4."""
    waiting = [(90, 6, DOWN, 0)] * 4 + [(91, 4, DOWN, 0), (92, 2, DOWN, 0)]
    state = _state([(8, DOWN, [0] * 5), (0, IDLE, []), (0, IDLE, [])], waiting)
    car = state.cars[0]
    assert room_along(state, car, [4, 2], DOWN)  # 5 + 1 at floor 4: room at 2
    assert not room_along(state, car, [6, 4, 2], DOWN)  # 5 + 4 at floor 6: full at 4
    assert room_along(state, car, [9, 6], DOWN)  # floor 9 is behind it: not a stop of this sweep


def test_a_stop_on_the_way_is_only_given_for_a_queue_of_the_way_it_goes_on():
    """Car 0 at floor 3 going up to a committed floor stop at 8. Floor 6's queue goes down: a stop
    there on the way up (served upward, Command.ways) would board nobody, so `_along` gives it
    none; floor 5's queue goes up, and gets the stop."""
    waiting = [(40, 6, DOWN, 0), (41, 5, UP, 9)]
    state = _state([(3, UP, []), (0, IDLE, [9]), (0, IDLE, [9])], waiting)
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    shield.floors[8] = Commitment(8, IDLE, 0, state.step, state.time_s, "test")
    assert shield._along(state, 6, 30.0) is None
    assert shield._along(state, 5, 30.0) == 0
