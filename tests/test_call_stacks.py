"""Session 15's stacks (`Shield._stack_on`, 20 x 5): a car the controller sends through several calls
of one way holds them all, and the shield drives it along that sweep when the controller turns it
away."""

from __future__ import annotations

from liftshield.shield import Shield
from liftshield.shield.commitments import Commitment, route_eta
from liftshield.shield.shield import MAX_WAIT
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.state import DOWN, IDLE, UP
from tests.shield_snapshots import T

CONFIG20 = BuildingConfig(n_floors=20, n_elevators=5)
# The controller (ETD's way at the evening rush): car 0 up to the top down call at 16, to sweep
# down through 13 after it; the others parked where they are.
BASE = [16, 5, 1, 0, 19]


def _sweep_up(stacking: bool = True, age13: int = 1):
    """Car 0 at floor 10 going up, empty; down calls at 16 (10 steps old, committed to car 0) and
    13 (`age13` steps old, not committed yet). Cars 1-4 empty and parked at 5, 1, 0 and 19."""
    tpf = CONFIG20.ticks_per_floor
    cars = [(10 * tpf, UP, 0, False, []), (5 * tpf, IDLE, 0, False, []), (1 * tpf, IDLE, 0, False, []),
            (0, IDLE, 0, False, []), (19 * tpf, IDLE, 0, False, [])]
    waiting = sorted([(T - 10, 16, DOWN, 0), (T - age13, 13, DOWN, 2)])
    b = Building.from_snapshot(CONFIG20, T, cars, waiting)
    shield = Shield(CONFIG20)
    assert not shield.strict and shield.promise.commit_at_call and shield.promise.express
    assert shield.stacking
    shield.stacking = stacking
    state = b.state()
    shield.observe(state)
    shield.calls[(16, DOWN)] = Commitment(16, DOWN, 0, T - 10, state.time_s, "test")
    return shield, state, b


def test_a_call_on_the_sweep_the_controller_sends_a_committed_car_on_joins_its_stack():
    """Floor 13's new down call lies on car 0's sweep (up to 16, back down): the controller sends
    car 0 there, in time for both, and the shield's own sweep (16 first, then 13) is in time too.
    With stacks the call is car 0's and no car is driven; without, the shield commits a parked
    car (it is at_call: every call on arrival) and drives it there against the controller."""
    shield, state, _b = _sweep_up()
    step, margin = state.step_s, shield.settings.guard_margin_s
    e = route_eta(state, CONFIG20, 0, BASE[0], 13, DOWN)
    assert e is not None and e * step + margin <= 120 - 2  # the turning route serves 13 in time
    shield.plan(state, BASE)
    forced = shield.forced(state, BASE)
    assert shield.calls[(13, DOWN)].car == 0 and shield.calls[(16, DOWN)].car == 0
    assert forced == {0: (16, MAX_WAIT, forced[0][2], False)}  # the controller's target, kept
    etas = shield._sweep_etas(state, 0, shield._sweep_order(list(shield.calls.values())))
    assert [k.floor for k in shield._sweep_order(list(shield.calls.values()))] == [16, 13]
    assert etas[1] == etas[0] + CONFIG20.dwell_steps + 3 * CONFIG20.ticks_per_floor

    shield, state, _b = _sweep_up(stacking=False)
    shield.plan(state, BASE)
    forced = shield.forced(state, BASE)
    j = shield.calls[(13, DOWN)].car
    assert j != 0 and forced[j][0] == 13 and forced[j][0] != BASE[j]  # a parked car driven


def test_no_stack_where_the_shields_own_sweep_would_be_late():
    """The same sweep, floor 13's call older: the controller's route (up to 16 and straight back
    to 13, 18 steps) serves 13 in time either way, but the shield's own sweep stops at 16 first
    (a dwell more, 19 steps): at 74 s it still boards 13 by the bound with the margin and the call
    is stacked on car 0, at 76 s it would not, and it is not (a stack must survive the controller
    turning the car away)."""
    for age13, stacked in ((37, True), (38, False)):
        shield, state, _b = _sweep_up(age13=age13)
        step, margin = state.step_s, shield.settings.guard_margin_s
        budget = shield.max_wait_s - age13 * step
        assert route_eta(state, CONFIG20, 0, BASE[0], 13, DOWN) * step + margin <= budget
        k13 = Commitment(13, DOWN, 0, T - age13, state.time_s, "")
        k16 = shield.calls[(16, DOWN)]
        assert shield._sweep_etas(state, 0, [k16, k13])[1] == 19
        assert (19 * step + margin <= budget) == stacked
        shield.plan(state, BASE)
        shield.forced(state, BASE)
        assert (shield.calls[(13, DOWN)].car == 0) == stacked


def test_a_stacked_car_turned_away_is_driven_along_its_sweep_and_boards_both_in_time():
    """After the stack the controller turns car 0 down to the lobby and keeps the others parked,
    step after step (a policy defecting once the shield has trusted it): the shield drives car 0
    up to 16 first (its sweep's first stop, served the down way), then to 13, and both
    passengers board within the promised 120 s; no other car is needed."""
    shield, state, b = _sweep_up()
    shield.plan(state, BASE)
    shield.forced(state, BASE)
    assert shield.calls[(13, DOWN)].car == 0
    away = [0, 5, 1, 0, 19]
    first = shield.filter(state, away)
    assert first.targets[0] == 16
    for _ in range(80):
        b.step(shield.filter(b.state(), away).targets)
        if all(p.board >= 0 for p in b.passengers):
            break
    boarded = [p for p in b.passengers if p.origin in (13, 16)]
    assert len(boarded) == 2 and all(p.board >= 0 for p in boarded)
    assert max((p.board - p.arrival) * state.step_s for p in boarded) <= shield.max_wait_s
    assert all(state.cars[i].position == b.state().cars[i].position for i in (1, 2, 3, 4))


def test_a_car_left_with_part_of_its_stack_stays_busy():
    """Car 0 holds floor 16's and floor 13's down calls on its sweep, 13's now late on it (90 s
    old: 19 steps via 16 more) while car 1 stands at 13: plan moves 13's call to car 1. Car 0
    still holds 16's and takes no new call in the same plan: an up call at 8, which car 0 (two
    floors off) would otherwise get, goes to a free car. Before, a move freed the car it left
    whatever it still held, and car 0 was given the up call against its down sweep."""
    tpf = CONFIG20.ticks_per_floor
    cars = [(10 * tpf, UP, 0, False, []), (13 * tpf, IDLE, 0, False, []), (1 * tpf, IDLE, 0, False, []),
            (0, IDLE, 0, False, []), (19 * tpf, IDLE, 0, False, [])]
    waiting = [(T - 45, 13, DOWN, 2), (T - 10, 16, DOWN, 0), (T - 1, 8, UP, 12)]
    state = Building.from_snapshot(CONFIG20, T, cars, waiting).state()
    shield = Shield(CONFIG20)
    shield.observe(state)
    shield.calls[(16, DOWN)] = Commitment(16, DOWN, 0, T - 10, state.time_s, "test")
    shield.calls[(13, DOWN)] = Commitment(13, DOWN, 0, T - 45, state.time_s, "test")
    k13 = shield.calls[(13, DOWN)]
    assert shield._stack_eta(state, k13) * state.step_s + shield.settings.guard_margin_s > shield._budget(state, k13)
    assert shield._eta(state, 0, 8, UP) < shield._eta(state, 2, 8, UP)  # car 0 the nearest to 8
    shield.plan(state, BASE)
    assert shield.calls[(13, DOWN)].car == 1 and shield.calls[(16, DOWN)].car == 0
    assert shield.calls[(8, UP)].car not in (0, 1)
