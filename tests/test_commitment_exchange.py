"""Sessions 11 and 12's commitment rules at 10 x 3 (docs/shield.md, "Session 11", "Session 12"),
each on a snapshot built for it. Session 11: a call the free car would reach late is exchanged with
a committed car that boards it in time, and a car taken from its floor stops for a call is the one
that gives up fewest. Session 12: such a car keeps the stop at the call's own floor where it
passes it first, a floor's stop goes to a car the controller sends there only if that car is in
time, a floor whose able cars all flee its end-of-shaft detour is committed past its guard, a
floor's able cars are counted a step ahead, and a committed car the controller sends straight to
its call runs express where the shield's own drive would. Session 13: where no exchange keeps
both in time, a late call takes the car holding only the other way's call at its floor."""

from __future__ import annotations

from liftshield.shield import Shield
from liftshield.shield.commitments import Commitment, eta_steps
from liftshield.sim.building import Building
from liftshield.sim.state import DOWN, IDLE, UP
from tests.shield_snapshots import CONFIG, T, snapshot_shield as _shield


def test_a_late_call_is_exchanged_with_a_committed_car_that_boards_it_in_time():
    """The trace of the 128 s case: an up call at 8 past the guard, the only free car (0) at the
    top delivering a rider to the lobby first (late), car 1 passing 8 on its way up and committed
    to a down call at 6 that car 0 passes on its way down. Car 1 takes the up call, car 0 the
    down call, both in time."""
    waiting = [(T - 29, 8, UP, 9), (T - 25, 6, DOWN, 0), (T - 20, 1, DOWN, 0)]
    shield, state = _shield([(9, DOWN, [0]), (7, UP, [9]), (3, DOWN, [0] * 8)], waiting)
    shield.calls[(6, DOWN)] = Commitment(6, DOWN, 1, T - 25, state.time_s, "test")
    shield.calls[(1, DOWN)] = Commitment(1, DOWN, 2, T - 20, state.time_s, "test")
    assert shield._eta(state, 0, 8, UP) * state.step_s > 120 - 58 - shield.settings.guard_margin_s
    shield.plan(state, [0, 9, 0])
    assert shield.calls[(8, UP)].car == 1
    assert shield.calls[(6, DOWN)].car == 0
    assert shield.calls[(1, DOWN)].car == 2  # not in time for it: left where it was


def test_no_exchange_when_the_call_is_in_time_on_the_free_car():
    """An up call at 2 past the guard that car 0 (floor 3, a rider to the lobby first) boards in
    time, even against floor 2's interval: nothing is exchanged."""
    waiting = [(T - 29, 2, UP, 9), (T - 25, 6, DOWN, 0), (T - 20, 1, DOWN, 0)]
    shield, state = _shield([(3, DOWN, [0]), (7, UP, [9]), (3, DOWN, [0] * 8)], waiting)
    shield.calls[(6, DOWN)] = Commitment(6, DOWN, 1, T - 25, state.time_s, "test")
    shield.calls[(1, DOWN)] = Commitment(1, DOWN, 2, T - 20, state.time_s, "test")
    budget = shield._budget(state, Commitment(2, UP, -1, T - 29, state.time_s, ""))
    assert shield._eta(state, 0, 2, UP) * state.step_s <= budget - shield.settings.guard_margin_s
    shield.plan(state, [0, 9, 0])
    assert shield.calls[(2, UP)].car == 0
    assert shield.calls[(6, DOWN)].car == 1


def test_a_car_taken_from_floor_stops_is_the_one_giving_up_fewest():
    """No free car: car 0 (floor 5, sooner) holds floor 8's stop, car 1 (floor 2, delivering a
    rider to the lobby first) holds floor 2's, car 2 a call. An up call at 2 past the guard goes
    to car 1, whose stop at 2 the call serves; car 0 keeps floor 8."""
    waiting = [(T - 29, 2, UP, 9), (T - 5, 8, UP, 9), (T - 20, 7, DOWN, 0)]
    shield, state = _shield([(5, DOWN, []), (2, DOWN, [0]), (9, DOWN, [])], waiting)
    shield.floors[8] = Commitment(8, IDLE, 0, T, state.time_s, "test")
    shield.floors[2] = Commitment(2, IDLE, 1, T, state.time_s, "test")
    shield.calls[(7, DOWN)] = Commitment(7, DOWN, 2, T - 20, state.time_s, "test")
    assert shield._eta(state, 0, 2, UP) < shield._eta(state, 1, 2, UP)  # the old choice: car 0
    shield.plan(state, [5, 0, 7])
    assert shield.calls[(2, UP)].car == 1
    assert shield.floors[8].car == 0


def test_an_idle_car_is_not_sent_to_a_call_a_floor_stop_already_serves():
    """Car 1 holds floor 9's stop (held in reserve: the controller sends it down for now), and
    there everybody goes down, so that stop boards the down call at 9 (38 s old). Car 2, idle
    at the lobby, is left there for the floors below instead of being sent up as well."""
    waiting = [(T - 19, 9, DOWN, 0)]
    shield, state = _shield([(5, DOWN, [0]), (4, UP, []), (0, IDLE, [])], waiting)
    shield.floors[9] = Commitment(9, IDLE, 1, T, state.time_s, "test")
    assert 38 >= shield.settings.idle_guard_s
    shield.plan(state, [0, 0, 0])
    assert (9, DOWN) not in shield.calls
    assert shield.floors[9].car == 1


def test_among_late_cars_taken_from_floor_stops_the_soonest():
    """No free car, and neither floor-held car boards the up call at 2 in time: car 1 (at the top,
    a rider to the lobby first) holds floor 2's own stop, car 0 (at 7, the same) floor 8's. The
    sooner one, car 0, is taken, not the one giving up fewer stops (car 2, full, holds a call)."""
    waiting = [(T - 29, 2, UP, 9), (T - 5, 8, UP, 9), (T - 20, 5, DOWN, 0)]
    shield, state = _shield([(7, DOWN, [0]), (9, DOWN, [0]), (4, UP, [9] * 8)], waiting)
    shield.floors[8] = Commitment(8, IDLE, 0, T, state.time_s, "test")
    shield.floors[2] = Commitment(2, IDLE, 1, T, state.time_s, "test")
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 2, T - 20, state.time_s, "test")
    budget = shield._budget(state, Commitment(2, UP, -1, T - 29, state.time_s, "")) - shield.settings.guard_margin_s
    assert shield._eta(state, 0, 2, UP) < shield._eta(state, 1, 2, UP)
    assert shield._eta(state, 0, 2, UP) * state.step_s > budget
    shield.plan(state, [0, 0, 5])
    assert shield.calls[(2, UP)].car == 0


def test_a_car_taken_for_its_floors_call_keeps_the_stop_it_passes_first():
    """The trace of 590001782: car 2 holds floor 4's stop and carries a rider up past it to 8;
    floor 4's down call passes the guard with cars 0 and 1 full and committed. Car 2 takes the
    call (via floor 8 and back) and keeps the stop, which it makes first, on its way up."""
    waiting = [(T - 29, 4, DOWN, 0), (T - 20, 7, DOWN, 0), (T - 20, 9, DOWN, 0)]
    shield, state = _shield([(6, DOWN, [0] * 8), (3, UP, [9] * 8), (1, UP, [8])], waiting)
    shield.calls[(7, DOWN)] = Commitment(7, DOWN, 0, T - 20, state.time_s, "test")
    shield.calls[(9, DOWN)] = Commitment(9, DOWN, 1, T - 20, state.time_s, "test")
    shield.floors[4] = Commitment(4, IDLE, 2, T, state.time_s, "test")
    base = [0, 9, 8]
    shield.plan(state, base)
    assert shield.calls[(4, DOWN)].car == 2
    assert shield.floors[4].car == 2
    assert shield.forced(state, base)[2][0] == 4  # the stop first: it boards nobody bound down


def test_a_car_sent_to_a_floor_late_does_not_take_its_stop():
    """The trace of 599003442: floor 9 has waited 50 s without a stop; the controller sends car 0,
    boarding six riders at the lobby, there (late: a stop for each rider), while car 1, empty at
    floor 5, is in time. The floor's stop goes to car 1."""
    waiting = [(T - 25, 9, DOWN, 0)]
    shield, state = _shield([(0, UP, [1, 2, 3, 4, 5, 6]), (5, IDLE, []), (0, IDLE, [])], waiting)
    gap, margin, interval = 50.0, shield.settings.guard_margin_s, shield.service_interval_s

    def eta(i):
        return eta_steps(state, CONFIG, i, 9, IDLE, shield.promise.express) * state.step_s

    assert shield._floor_gap(state, 9) == gap and gap >= shield.service_guard_s
    assert gap + eta(0) + margin >= interval > gap + eta(1) + margin
    shield.plan(state, [9, 5, 0])
    assert shield.floors[9].car == 1


def test_a_floor_whose_able_cars_all_flee_is_committed_past_its_guard():
    """The trace of 590001070: floor 9 has waited 40 s; cars 0 and 1, turned down at floors 7 and
    8 with riders for the lobby, can stop there only by the end-of-shaft detour, and the
    controller drives both away; car 2 is too far below. Two cars in time, but both leave the
    detour's reach together: the floor is committed now."""
    waiting = [(T - 20, 9, DOWN, 0)]
    shield, state = _shield([(7, DOWN, [0]), (8, DOWN, [0, 3]), (2, DOWN, [0])], waiting)
    base = [0, 0, 0]
    assert [shield._able(state, i, 9) for i in range(3)] == [True, True, False]
    shield.plan(state, base)
    assert shield.floors[9].car in (0, 1)


def test_a_floor_is_committed_before_cars_driven_away_together_go_late():
    """The trace of 605000967: floor 9 has waited 48 s; cars 0 and 1, empty, side by side at
    floor 1, are driven down to the lobby (car 2 is full). Both are in time now and both late a
    step on: the floor is committed now, while one still is."""
    waiting = [(T - 24, 9, DOWN, 0)]
    shield, state = _shield([(1, DOWN, []), (1, DOWN, []), (2, DOWN, [0] * 8)], waiting)
    gap, margin, interval, step = 48.0, shield.settings.guard_margin_s, shield.service_interval_s, state.step_s
    e = eta_steps(state, CONFIG, 0, 9, IDLE, shield.promise.express)
    assert shield._floor_gap(state, 9) == gap
    assert gap + margin + e * step < interval <= gap + step + margin + (e + 1) * step
    shield.plan(state, [0, 0, 0])
    assert shield.floors[9].car in (0, 1)


def test_a_car_the_controller_sends_to_its_call_the_other_way_runs_express():
    """The trace of 608001957: car 1, committed to floor 8's down call, is sent up there by the
    controller itself, in time: the shield keeps that target, and now runs it express, as its
    own drive against the call's way would (a call lit on the way during the step would stop a
    plain car and board a rider bound past the floor: floor 8 went 92 s without a stop)."""
    waiting = [(T - 20, 8, DOWN, 0)]
    shield, state = _shield([(5, DOWN, [0]), (1, UP, []), (9, DOWN, [0] * 8)], waiting)
    shield.calls[(8, DOWN)] = Commitment(8, DOWN, 1, T - 20, state.time_s, "test")
    base = [0, 8, 0]
    target, _rule, _why, express = shield.forced(state, base)[1]
    assert target == 8 and express


def test_a_late_call_takes_the_car_holding_the_other_way_at_its_floor():
    """The trace of 590000457 (a wait of 134 s) at 78 s: floor 6 has both ways waiting (up 68 s, down 70 s,
    no stop yet: 20 s left of its interval). Car 2, empty, arriving up at floor 6 (5.5), holds
    call 6 down; car 1 (6.5, going down) holds calls 4 and 5 down; call 6 up passes its guard and
    the only free car, car 0 at the top with three riders going down (doors open), is late for it
    by its wait (~136 s). Car 0 boards 6 down in time for that call's wait (50 s left) though not
    for the floor's interval (20 s), so no plain exchange applies. Car 2 takes 6 up, in time, and
    hands 6 down to car 0 (before the repair 6 up went to car 0, and waited 134 s)."""
    tpf = CONFIG.ticks_per_floor
    a = T - 39  # the trace's step 39 (78 s) is the snapshot's step T
    waiting = [(a + 32, 3, DOWN, 0),
               (a + 31, 4, UP, 5), (a + 32, 4, UP, 9), (a + 34, 4, UP, 5),
               (a + 5, 4, DOWN, 1), (a + 30, 4, DOWN, 2), (a + 30, 4, DOWN, 3), (a + 33, 4, DOWN, 2),
               (a + 37, 4, DOWN, 2),
               (a + 5, 5, DOWN, 0),
               (a + 5, 6, UP, 8), (a + 6, 6, UP, 8), (a + 7, 6, UP, 7),
               (a + 4, 6, DOWN, 0), (a + 4, 6, DOWN, 4), (a + 7, 6, DOWN, 0), (a + 8, 6, DOWN, 1),
               (a + 33, 7, DOWN, 0), (a + 37, 7, DOWN, 3)]
    waiting.sort(key=lambda p: p[0])
    # (tick, direction, dwell, doors, riders): car 0 at 9 with its doors open, car 1 at 6.5
    # going down, car 2 at 5.5 going up (half a floor from 6).
    cars = [(9 * tpf, DOWN, 1, True, [5, 0, 3]), (13, DOWN, 0, False, [0]), (11, UP, 0, False, [])]
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    shield.calls[(6, DOWN)] = Commitment(6, DOWN, 2, a + 4, state.time_s, "test")
    shield.calls[(4, DOWN)] = Commitment(4, DOWN, 1, a + 5, state.time_s, "test")
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 1, a + 5, state.time_s, "test")
    step, margin, max_wait = state.step_s, shield.settings.guard_margin_s, shield.max_wait_s
    assert state.cars[2].position == 5.5 and state.cars[1].position == 6.5
    assert state.wait_up[6] == 68 and state.wait_down[6] == 70 and state.wait_up[6] >= shield.guard_s
    assert shield._floor_gap(state, 6) == 70  # 20 s of the interval left
    # Call 6 up is late on car 0 (the only free car) by its own wait, not just the interval.
    assert shield._eta(state, 0, 6, UP) * step + margin > max_wait - state.wait_up[6]
    # Car 0 boards 6 down in time for its wait, but not for the floor's interval: no plain exchange.
    e0 = shield._eta(state, 0, 6, DOWN) * step + margin
    assert e0 <= max_wait - state.wait_down[6]
    assert e0 > shield._budget(state, shield.calls[(6, DOWN)])
    # Car 2 boards 6 up within the call's budget.
    new = Commitment(6, UP, -1, a + 5, state.time_s, "")
    assert shield._eta(state, 2, 6, UP) * step <= shield._budget(state, new) - margin
    shield.plan(state, [5, 0, 6])
    assert shield.calls[(6, UP)].car == 2
    assert shield.calls[(6, DOWN)].car == 0
