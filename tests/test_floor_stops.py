"""Session 13's rules at 10 x 3 (docs/shield.md, "Session 13"), each on a snapshot taken from
the trace it came from, each failing on the shield before it: a car held for a floor's stop that
alone is in time keeps it, a committed car the controller sends to a late floor takes its stop, a
car stopping at its rider's floor holds that floor, a car driven to its call runs express where its
sweep would fill before its later stops past their guard, a floor whose able cars are all lost the next step is
committed, an early stop does not take the car a floor past its guard needs, the end floor of
the shaft goes to a committed car's sweep at its last step in time; from the fresh set
611,000,000..: an end floor's stop goes to a committed car that hands its call on, and a
commitment does not move to a car its riders' ride guard will turn back. Session 14's (docs/shield.md,
"Session 14"): a car at a floor with its doors open counts one more arrival there, an idle car is
not given a call early where it is a floor's last free car, a kept route to a call runs express
where its sweep would fill before a later stop past its guard, a stop `_along` adds counts one more
arrival at it."""

from __future__ import annotations

import copy

from liftshield.shield import Shield
from liftshield.shield.commitments import (Commitment, drive_target, eta_steps, needs_express,
                                           room_along, route_eta)
from liftshield.shield.shield import DETOUR_FLOORS, LAST_ABLE_CARS, RIDE, SERVICE, _passes, _stays_able
from liftshield.sim.building import Building
from liftshield.sim.state import DOWN, IDLE, UP
from tests.shield_snapshots import CONFIG, T, snapshot_shield as _shield


def test_a_car_held_for_a_floor_whose_call_is_late_keeps_the_stop():
    """The trace of 610004793 at 588 s: car 1 (floor 3, riders to 1 and the lobby) holds floor
    2's stop a floor away, in time, while floor 2's down call (72 s) is committed to car 0, late
    from floor 8; car 2, full for the lobby at 7, holds floor 4's stop. A down call at 5 (56 s,
    floor 5 stopped at 10 s ago) passes its guard with every car busy: car 2, in time for it,
    takes it, not car 1, the sooner, and car 1 keeps floor 2's stop (taken, it left floor 2 to
    the late car: 92 s without a stop)."""
    tpf = CONFIG.ticks_per_floor
    waiting = [(T - 36, 2, DOWN, 0), (T - 28, 5, DOWN, 0), (T - 25, 4, DOWN, 0)]
    cars = [(8, DOWN, []), (3, DOWN, [0, 1]), (7, DOWN, [0] * 8)]
    # Ten seconds ago car 1 stopped at floor 5 (with room): the call's bound is its own wait.
    before = [(f * tpf, d, 0, f == 5, list(r)) for f, d, r in [cars[0], (5, DOWN, [0, 1]), cars[2]]]
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(Building.from_snapshot(CONFIG, T - 5, before, waiting).state())
    state = Building.from_snapshot(CONFIG, T, [(f * tpf, d, 0, False, list(r)) for f, d, r in cars],
                                   waiting).state()
    shield.observe(state)
    shield.calls[(2, DOWN)] = Commitment(2, DOWN, 0, T - 36, state.time_s, "test")
    shield.floors[2] = Commitment(2, IDLE, 1, T, state.time_s, "test")
    shield.floors[4] = Commitment(4, IDLE, 2, T, state.time_s, "test")
    step, margin = state.step_s, shield.settings.guard_margin_s
    # Floor 2's call is late on car 0; car 1's stop there is in time.
    assert shield._eta(state, 0, 2, DOWN) * step + margin > shield._budget(state, shield.calls[(2, DOWN)])
    assert shield._eta(state, 1, 2, IDLE) * step + margin <= shield._budget(state, shield.floors[2])
    # The call at 5 is past its guard; car 2 is in time for it, car 1 sooner (the old choice).
    assert state.wait_down[5] == 56 and state.wait_down[5] >= shield.guard_s
    budget = shield._budget(state, Commitment(5, DOWN, -1, T - 28, state.time_s, "")) - margin
    assert shield._eta(state, 2, 5, DOWN) * step <= budget
    assert shield._eta(state, 1, 5, DOWN) < shield._eta(state, 2, 5, DOWN)
    shield.plan(state, [2, 1, 0])
    assert shield.calls[(5, DOWN)].car == 2
    assert shield.floors[2].car == 1


def test_a_committed_car_the_controller_sends_to_a_late_floor_takes_its_stop():
    """The trace of 609001071 (tests/cases/10x3-white_box-bursts-609001071.json, 404 s): floor 9
    has waited 48 s without a stop; car 0, empty, going up at 7.5 from the lobby, is committed to
    floor 8's down call and the controller sends it to floor 9 itself (its route back to 8 turns
    there), in time for floor 9's interval, its call at 8 still in time after the stop. The only
    free car able to stop at 9, car 1, loading six riders at the lobby, is ~46 s off: late. The
    floor's stop goes to car 0 (before the repair it went to car 1, and floor 9 went 92 s)."""
    tpf = CONFIG.ticks_per_floor
    # The snapshot's own state (positions in ticks, car 1 loading with its doors open, car 2
    # delivering three riders at floor 1), without the queues at floors 6 and 7.
    cars = [(15, UP, 0, False, []),                      # car 0 at 7.5, empty, going up
            (0, UP, 1, True, [5, 3, 7, 3, 1, 9]),        # car 1 at the lobby, loading six riders
            (1 * tpf, DOWN, 0, True, [0, 0, 0])]         # car 2 at floor 1, three riders for 0
    waiting = [(T - 35, 8, DOWN, 0), (T - 24, 9, DOWN, 3), (T - 24, 9, DOWN, 8)]
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    assert state.cars[0].position == 7.5
    # As in the trace, floor 8 had a stop with room 52 s before (its down call has waited 70 s).
    shield._last_service[8] = state.time_s - 52
    shield.calls[(8, DOWN)] = Commitment(8, DOWN, 0, T - 35, state.time_s, "test")
    base = [9, 1, 0]  # nearest-car's targets at that step: car 0 sent up to floor 9

    gap, margin, interval, step = 48.0, shield.settings.guard_margin_s, shield.service_interval_s, state.step_s
    assert shield._floor_gap(state, 9) == gap and gap >= shield.service_guard_s
    assert 9 not in shield.floors and (9, DOWN) not in shield.calls
    # The free cars: car 1 the only one able to stop at 9, and late for floor 9's interval.
    assert [shield._able(state, i, 9) for i in (1, 2)] == [True, False]
    e1 = eta_steps(state, CONFIG, 1, 9, IDLE, shield.promise.express)
    assert gap + e1 * step + margin >= interval
    # Car 0: committed to 8 down, sent to 9 by the controller (base), and in time there.
    assert [k.car for k in shield.commitments()] == [0]
    e0 = route_eta(state, CONFIG, 0, base[0], 9, IDLE)
    assert base[0] == 9 and e0 is not None
    assert gap + e0 * step + margin < interval
    # Its call at 8, boarded on the way down from 9 after the stop, stays in time.
    k = shield.calls[(8, DOWN)]
    assert shield._floor_gap(state, 8) == 52.0
    assert (e0 + CONFIG.dwell_steps + 1 + tpf) * step + margin <= shield._budget(state, k)

    shield.plan(state, base)
    assert shield.floors[9].car == 0
    assert shield.calls[(8, DOWN)].car == 0


def test_a_committed_car_stops_at_its_riders_floor_short_of_its_call_and_holds_that_floor():
    """The trace of 610000929 at 112 s: every car committed (car 0, seven riders for the lobby, to
    the calls at 4; car 2, empty, to the down call at 8; car 1 to the down call at 1), so no free
    car for floor 9, whose down queue has waited 26 s, past its service guard. Car 1 goes up to
    deliver a rider at 9 first: its drive target is the floor itself, short of its call, and it
    stops there anyway. It takes floor 9's stop, served the way it goes on from there (down, to
    its call at 1), both in time (before, refused for its target being the floor, floor 9 went
    92 s without a stop)."""
    waiting = [(T - 30, 4, UP, 6), (T - 9, 4, DOWN, 0), (T - 30, 8, DOWN, 2),
               (T - 12, 1, DOWN, 0), (T - 13, 9, DOWN, 7)]
    shield, state = _shield([(3, UP, [0] * 7), (4, UP, [9]), (5, UP, [])], waiting)
    shield.calls[(4, UP)] = Commitment(4, UP, 0, T - 30, state.time_s, "test")
    shield.calls[(4, DOWN)] = Commitment(4, DOWN, 0, T - 9, state.time_s, "test")
    shield.calls[(8, DOWN)] = Commitment(8, DOWN, 2, T - 30, state.time_s, "test")
    shield.calls[(1, DOWN)] = Commitment(1, DOWN, 1, T - 12, state.time_s, "test")
    call = shield.calls[(1, DOWN)]
    gap, margin, interval, step = 26.0, shield.settings.guard_margin_s, shield.service_interval_s, state.step_s
    assert shield._floor_gap(state, 9) == gap and gap >= shield.service_guard_s
    assert drive_target(state, call) == 9 != call.floor  # its rider's floor, short of its call
    assert gap + eta_steps(state, CONFIG, 1, 9, IDLE, True) * step + margin < interval
    shield.plan(state, [9, 9, 9])
    # No free car: every car still holds a call (rule 5 falls to `_along`).
    assert {k.car for k in shield.calls.values()} == {0, 1, 2}
    assert shield.calls[(1, DOWN)].car == 1
    assert 9 in shield.floors and shield.floors[9].car == 1
    assert "on its way to floor 1" in shield.floors[9].reason


def test_a_car_driven_to_its_call_runs_express_where_its_sweep_would_fill_before_its_later_call():
    """The trace of 609001943 at 452 s: car 0, between floors 6 and 5 on its way down with three
    riders for the lobby, is committed to the down calls at 4 (2 waiting) and 2 (2 waiting); floor
    5's down queue of 4 is committed to car 1. The controller (the fallback) sends car 0 to the
    lobby, a route not kept, so the shield drives it itself to its nearest commitment, floor 4.
    needs_express alone says a plain run will do (3 riders + floor 5's 4 leave room at 4), but a
    plain car stops at 5 and at 4, boarding both queues, and reaches floor 2 full (it went 92 s
    without a stop). The car runs express to 4."""
    waiting = [(T - 32, 2, DOWN, 0), (T - 29, 2, DOWN, 0),
               (T - 29, 4, DOWN, 1), (T - 8, 4, DOWN, 0),
               (T - 30, 5, DOWN, 0), (T - 19, 5, DOWN, 0), (T - 11, 5, DOWN, 2), (T - 8, 5, DOWN, 0),
               (T - 20, 9, DOWN, 0), (T - 8, 9, DOWN, 0)]
    tpf = CONFIG.ticks_per_floor
    cars = [(11 * tpf // 2, DOWN, 0, False, [0, 0, 0]),  # floor 5.5, going down
            (6 * tpf, UP, 0, False, [8]), (13 * tpf // 2, UP, 0, False, [])]
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    shield.calls[(2, DOWN)] = Commitment(2, DOWN, 0, T - 32, state.time_s, "test")
    call4 = shield.calls[(4, DOWN)] = Commitment(4, DOWN, 0, T - 29, state.time_s, "test")
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 1, T - 30, state.time_s, "test")
    shield.floors[9] = Commitment(9, IDLE, 2, T, state.time_s, "test")
    car = state.cars[0]
    assert 5 < car.position < 6 and car.direction == DOWN and car.load == 3
    assert [state.waiting[f] for f in (2, 4, 5)] == [2, 2, 4]
    base = [0, 8, 9]
    # Preconditions: needs_express alone lets the drive to 4 run plain (room for floor 5's queue,
    # in time with a stop there); boarding floor 5's and 4's queues leaves no room at floor 2.
    slack = shield._budget(state, call4) - shield.settings.guard_margin_s
    assert not needs_express(state, CONFIG, call4, 4, slack, True)
    assert room_along(state, car, [5, 4], DOWN)
    assert not room_along(state, car, [5, 4, 2], DOWN)
    target, _rule, _why, express = shield.forced(state, base)[0]
    assert target == 4  # driven by the shield to its nearest commitment, the controller's route not kept
    assert express


def test_a_floor_whose_able_cars_are_all_lost_next_step_is_committed_past_its_guard():
    """The trace of 605004275 (tests/cases/10x3-abandon_before_guard-second_entrance-605004275.json,
    464 s): floor 9's down queue has waited 34 s without a stop, past the guard. Car 2, at 6 with a
    rider for the lobby, can stop at 9 only by the end-of-shaft detour, exactly 3 floors off, and
    the controller drives it down, out of the detour's reach a step on. Car 0, going up at 4.5 with
    a rider for 5, passes 9, but it is sent to 5, where a down call is lit: it is about to board
    a rider bound away (`_stays_able` false). Car 1 (at 4, a rider for the lobby) cannot stop at 9.
    Two cars in time a step ahead, yet both lost the next step: the floor is committed now
    (before the repair nothing was, both were lost and floor 9 went 92 s without a stop)."""
    tpf = CONFIG.ticks_per_floor
    waiting = [(T - 17, 9, DOWN, 0), (T - 17, 9, DOWN, 3), (T - 17, 9, DOWN, 5), (T - 2, 5, DOWN, 0)]
    cars = [(9, UP, 0, False, [5]),            # car 0 at 4.5, going up, its rider for 5
            (4 * tpf, DOWN, 0, False, [0]),    # car 1 at 4, going down, its rider for the lobby
            (6 * tpf, DOWN, 0, False, [0])]    # car 2 at 6, going down, its rider for the lobby
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    base = [5, 0, 0]  # the controller's targets: car 0 to its rider's floor, cars 1 and 2 down
    assert [state.cars[i].position for i in range(3)] == [4.5, 4.0, 6.0]
    assert state.hall_down[5] and state.hall_down[9]

    gap, margin, interval, step = 34.0, shield.settings.guard_margin_s, shield.service_interval_s, state.step_s
    assert shield._floor_gap(state, 9) == gap and gap >= shield.service_guard_s
    assert not shield.commitments()
    # Both free cars able to stop at 9 now (car 2 only by the detour), car 1 not.
    assert [shield._able(state, i, 9) for i in range(3)] == [True, False, True]
    assert _passes(state.cars[0], 9, state.capacity) and not _passes(state.cars[2], 9, state.capacity)
    # Counted a step ahead (car 2 driven away a step further off), both are still in time: two
    # able cars, more than the last LAST_ABLE_CARS, and neither late now.
    eta = {i: eta_steps(state, CONFIG, i, 9, IDLE, shield.promise.express) for i in (0, 2)}
    away = {i: (base[i] - state.cars[i].position) * (9 - state.cars[i].position) < 0 for i in (0, 2)}
    assert away == {0: False, 2: True}
    able = [i for i in (0, 2) if gap + step + margin + (eta[i] + away[i]) * step < interval]
    assert able == [0, 2] and len(able) > LAST_ABLE_CARS
    assert all(gap + eta[i] * step + margin < interval for i in (0, 2))
    # Not every able car flees (car 0 is not driven away): the earlier "fleeing" rule does not fire.
    # Car 2 leaves the detour's reach a step on; car 0 boards the down call at 5 (bound away from 9).
    assert abs(9 - state.cars[2].position) == DETOUR_FLOORS
    assert abs(9 - state.cars[2].position) + 1 / tpf > DETOUR_FLOORS and not state.cars[2].doors_open
    assert not _stays_able(state, 0, base[0], 9)

    shield.plan(state, base)
    assert 9 in shield.floors
    assert shield.floors[9].car in (0, 2)  # car 2 (stops in ~12 s), as in the trace
    assert "leaving its detour's reach or about to board riders bound away" in shield.floors[9].reason


def test_an_early_stop_does_not_take_the_car_sent_to_a_floor_past_its_guard():
    """The trace of 590000361 (tests/cases/10x3-turn_at_floors-pattern-590000361.json, 116 s,
    fallback mode): floor 8's up call has waited 34 s (past the guard) and has two able cars: car
    2, empty at floor 7, sent up to 8 by nearest-car, and car 0 (at 6.5 going up with two riders
    for 7), which at 7 boards a rider bound down, so it does not stay able for 8. Floor 6's down
    call is 2 s old (under the guard): car 2 is its only free able car, and driven to 8 it boards
    the up call there, bound away from 6 (`losing`). Before the repair floor 6 was committed early
    to car 2, which turned back, and floor 8 went 94 s without a stop; now floor 6 is not
    committed to car 2, and car 2 is left free (to go on to 8)."""
    tpf = CONFIG.ticks_per_floor
    # The snapshot's own state (positions in ticks), without the down queues at floors 1, 2, 4.
    cars = [(13, UP, 0, False, [7, 7]),           # car 0 at 6.5 going up, two riders for 7
            (5 * tpf, DOWN, 1, True, [0, 0, 0]),  # car 1 at floor 5, three riders for the lobby
            (7 * tpf, UP, 0, False, [])]          # car 2 at floor 7 going up, empty
    waiting = [(T - 17, 8, UP, 9), (T - 2, 7, DOWN, 0), (T - 1, 6, DOWN, 2)]
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    base = [7, 0, 8]  # nearest-car's targets at that step
    assert state.cars[0].position == 6.5 and state.cars[2].position == 7.0
    assert not shield.commitments()

    margin, interval, step = shield.settings.guard_margin_s, shield.service_interval_s, state.step_s
    # Floor 8 past its guard, floor 6 (2 s) under it.
    assert shield._floor_gap(state, 8) == 34.0 >= shield.service_guard_s
    assert shield._floor_gap(state, 6) == 2.0 < shield.service_guard_s
    # Floor 8: car 2, sent there, able to stop there; car 0 able too but not staying so (the down
    # call at 7 it is driven to); car 1 not able. No other car stays able for 8.
    assert base[2] == 8 and shield._able(state, 2, 8)
    assert shield._able(state, 0, 8) and not _stays_able(state, 0, base[0], 8)
    assert not shield._able(state, 1, 8)
    # Floor 6: car 2 the only able car, about to board a rider bound away (`losing`), in time:
    # the last able car, which rule 5 used to commit early.
    assert [i for i in range(3) if shield._able(state, i, 6)] == [2]
    assert not _stays_able(state, 2, base[2], 6)
    e2 = eta_steps(state, CONFIG, 2, 6, IDLE, shield.promise.express)
    assert 2.0 + e2 * step + margin < interval
    assert 1 <= LAST_ABLE_CARS

    shield.plan(state, base)
    assert 6 not in shield.floors or shield.floors[6].car != 2
    assert all(k.car != 2 for k in shield.commitments())  # car 2 left free ...
    assert 2 not in shield.forced(state, base)  # ... to the controller's target, floor 8


def _sweep(gap_steps):
    """The state of 590001102 at 50 s, floor 9's down queue `gap_steps` steps old: car 0 (floor 5)
    and car 1 (floor 3), empty, going up to down calls at 6 and 5; car 2, empty at the lobby,
    holding floor 1's stop (its down queue 46 s old). Floors 2, 3 and 8's queues are left out."""
    waiting = [(T - 25, 6, DOWN, 0), (T - 21, 5, DOWN, 0), (T - 23, 1, DOWN, 0),
               (T - gap_steps, 9, DOWN, 0)]
    shield, state = _shield([(5, UP, []), (3, UP, []), (0, IDLE, [])], waiting)
    shield.calls[(6, DOWN)] = Commitment(6, DOWN, 0, T - 25, state.time_s, "test")
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 1, T - 21, state.time_s, "test")
    shield.floors[1] = Commitment(1, IDLE, 2, T, state.time_s, "test")
    return shield, state


def test_the_top_floor_goes_to_a_sweep_up_only_at_its_last_step_in_time():
    """The trace of 590001102 (tests/cases/10x3-fixed-pattern-590001102.json, 50 s): floor 9's down
    call past its guard with no free car (every car committed); car 2 heading up from the lobby,
    its only commitment floor 1's stop, floor 9 beyond it on the same sweep. Floor 9's queue goes
    down, the other way, but at the top of the shaft everyone goes down: at the last step car 2
    is in time (driven away a step, it would be late) floor 9's stop goes to car 2, on its way to
    floor 1 (before the repair `_along` refused floor 9, and it went 94 s without a stop). Three
    steps earlier, car 2 still in time a step later, it does not: another car may still come."""
    base = [0, 0, 0]  # the policy's targets at that step
    for gap_steps, given in ((16, False), (19, True)):
        shield, state = _sweep(gap_steps)
        margin, interval, step = shield.settings.guard_margin_s, shield.service_interval_s, state.step_s
        gap = gap_steps * step
        assert shield._floor_gap(state, 9) == gap and gap >= shield.service_guard_s
        # No free car: every car holds a commitment; car 2's only one is floor 1's stop, its drive up.
        assert sorted(shield._by_car()) == [0, 1, 2]
        assert [k.floor for k in shield._by_car()[2]] == [1]
        assert drive_target(state, shield.floors[1]) == 1 and state.cars[2].position == 0
        # Floor 9's queue goes down only, and nobody has committed it.
        assert state.hall_down[9] and not state.hall_up[9] and 9 not in shield.floors
        # Car 2 stops at 9 after its stop at 1: in time now.
        e = eta_steps(state, CONFIG, 2, 9, IDLE, True) + CONFIG.dwell_steps + 1
        assert gap + e * step + margin < interval
        later = gap + step + margin + (e + 1) * step  # driven away a step
        shield.plan(state, base)
        if given:
            assert later >= interval  # the last step it is in time
            assert 9 in shield.floors, "floor 9 not given at car 2's last step in time"
            assert shield.floors[9].car == 2
            assert "on its way to floor 1" in shield.floors[9].reason
        else:
            assert later < interval  # still in time a step later
            assert 9 not in shield.floors
        assert shield.floors[1].car == 2


def test_an_end_floor_past_its_guard_takes_a_committed_car_whose_call_another_boards_on_its_way():
    """The trace of 611000456 (/work/scratch/10x3-turn_at_floors-replay-611000456.json, 42 s):
    three cars that were parked at floor 8 each hold one down call below as idle cars: car 0
    (doors open at 6, a rider for the lobby) call 5, 42 s old; car 1 (6.5, going down, a rider
    for the lobby) call 2, 40 s; car 2 (empty at 6, going down) call 4, 40 s, all under their
    guard (56 s). Floor 9's down call is 26 s old, at its service guard, and nobody holds its
    stop: no free car, and no committed car's drive passes the top of the shaft (`_along` gives
    nothing). Car 1, the soonest there (~10 s, in time for floor 9's interval), holds only call
    2, which car 2 boards on its way down to call 4 keeping it (`_shares`): car 1 takes floor
    9's stop and hands call 2 to car 2. Before the repair nothing was committed, the cars ran on down, and floor 9 waited for a car
    from the lobby: 92 s without a stop."""
    tpf = CONFIG.ticks_per_floor
    now = 21  # the trace's step; its arrivals, moved to the snapshot's step T
    waiting = [(T - now + a, f, d, g) for a, f, d, g in
               [(0, 5, DOWN, 0), (1, 2, DOWN, 0), (1, 4, DOWN, 0), (8, 9, DOWN, 2), (9, 0, UP, 8),
                (14, 3, DOWN, 0), (20, 5, DOWN, 0)]]
    cars = [(6 * tpf, DOWN, 1, True, [0]),    # car 0 at 6, doors open, its rider for the lobby
            (13, DOWN, 0, False, [0]),        # car 1 at 6.5, going down, its rider for the lobby
            (6 * tpf, DOWN, 0, False, [])]    # car 2 at 6, empty, going down
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 0, T - now, state.time_s, "test")
    shield.calls[(2, DOWN)] = Commitment(2, DOWN, 1, T - now + 1, state.time_s, "test")
    shield.calls[(4, DOWN)] = Commitment(4, DOWN, 2, T - now + 1, state.time_s, "test")
    base = [8, 8, 8]  # the policy's targets at that step
    step, margin, interval = state.step_s, shield.settings.guard_margin_s, shield.service_interval_s
    assert [state.cars[i].position for i in range(3)] == [6.0, 6.5, 6.0]

    # Floor 9: its down call 26 s old, at its service guard, its stop held by nobody.
    gap = shield._floor_gap(state, 9)
    assert gap == 26.0 and gap >= shield.service_guard_s
    assert state.hall_down[9] and 9 not in shield.floors and (9, DOWN) not in shield.calls
    # Every car committed, one call each; no committed car's drive passes floor 9.
    assert {i: [(k.floor, k.direction) for k in ks] for i, ks in shield._by_car().items()} == \
        {0: [(5, DOWN)], 1: [(2, DOWN)], 2: [(4, DOWN)]}
    assert shield._along(state, 9, gap) is None
    # Every car can stop at 9 in time (car 1 soonest, ~10 s), each call under its guard.
    eta = {i: eta_steps(state, CONFIG, i, 9, IDLE, shield.promise.express) for i in range(3)}
    assert all(shield._able(state, i, 9) and gap + eta[i] * step + margin < interval for i in range(3))
    assert eta[1] < min(eta[0], eta[2])
    assert state.wait_down[2] == 40.0 and all(
        state.wait_down[g] + step <= shield.guard_s for g in (2, 4, 5))
    # Car 2, on its way down to call 4, boards call 2 in time keeping its own (car 1 left out).
    call2 = shield.calls[(2, DOWN)]
    without = copy.deepcopy(shield)
    del without.calls[(2, DOWN)]
    assert without._shares(state, call2, shield._budget(state, call2) - margin) == 2

    shield.plan(state, base)
    assert 9 in shield.floors, "floor 9 left without a stop past its guard"
    assert shield.floors[9].car == 1
    assert shield.calls[(2, DOWN)].car == 2, "car 1's call 2 not handed to car 2"
    assert "its call 2 to car 2" in shield.floors[9].reason
    assert shield.calls[(4, DOWN)].car == 2 and shield.calls[(5, DOWN)].car == 0


def test_a_floor_stop_does_not_move_to_a_car_its_riders_would_turn_back():
    """The trace of 611004002 (/work/scratch/10x3-white_box-interfloor-611004002.json, 402 s):
    floor 9's stop (its down call 14 s old) is committed to car 2, empty, its doors open at
    floor 8; car 1 (at 6 going down, a rider for 5) holds floor 0's stop. The white-box
    controller sends car 2 down to the lobby (a route that leaves floor 9, refused by
    `_reserve`) and car 0, half a floor above the lobby heading down with four riders for the
    lobby, the first aboard 72 s, up to floor 9. Car 0's route reaches floor 9 in time for the
    stop, but its riders would pass the ride guard (100 s) on the way, carried away from the
    lobby: before the repair the stop moved to car 0, the ride guard turned it back at floor 6
    and floor 9 went 92 s without a stop. The stop stays on car 2, which the shield drives to 9."""
    tpf = CONFIG.ticks_per_floor
    # The snapshot's own state at 402 s (positions in ticks), its steps shifted to T.
    cars = [(1, DOWN, 0, False, [0, 0, 0, 0]),  # car 0 at 0.5 going down, four riders for the lobby
            (6 * tpf, DOWN, 0, False, [5]),     # car 1 at floor 6 going down, a rider for 5
            (8 * tpf, IDLE, 1, True, [])]       # car 2 at floor 8, empty, doors open
    waiting = [(T - 25, 5, DOWN, 0), (T - 21, 0, UP, 7), (T - 19, 1, UP, 6), (T - 19, 3, DOWN, 1),
               (T - 16, 5, DOWN, 4), (T - 12, 2, UP, 8), (T - 7, 9, DOWN, 0), (T - 3, 0, UP, 8)]
    shield = Shield(CONFIG)
    assert shield.strict
    # 72 s earlier car 0 already carried riders for the lobby (the shield's rider ages come from
    # what it observed): then at floor 7 going down, doors shut.
    before = [(7 * tpf, DOWN, 0, False, [0]), (9 * tpf, DOWN, 0, False, []), (8 * tpf, UP, 0, False, [])]
    shield.observe(Building.from_snapshot(CONFIG, T - 36, before, []).state())
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield.observe(state)
    assert state.cars[0].position == 0.5 and state.cars[0].direction == DOWN
    shield.floors[0] = Commitment(0, IDLE, 1, T - 12, state.time_s, "test")
    k = shield.floors[9] = Commitment(9, IDLE, 2, T - 6, state.time_s, "test")
    base = [9, 0, 0]  # the controller's targets: car 0 up to floor 9, cars 1 and 2 down to the lobby

    step, margin, guard = state.step_s, shield.settings.guard_margin_s, shield.settings.ride_guard_s
    budget = shield._budget(state, k)
    # Car 2's own route leaves floor 9 (and it is not held in reserve).
    assert route_eta(state, CONFIG, 2, base[2], 9, IDLE, True) is None
    assert not shield._reserve(state, k, budget, base[2])
    # Car 0, free and sent to 9: its route reaches floor 9 in time for the stop ...
    assert all(x.car != 0 for x in shield.commitments())
    e0 = route_eta(state, CONFIG, 0, base[0], 9, IDLE, True)
    assert e0 is not None and e0 * step + margin <= budget
    assert shield._route_kept(state, k, 0, base[0])
    # ... but its riders, aboard 72 s (under the ride guard now), pass it on the way ...
    age = state.time_s - min(t for t in shield._call_since[0] if t is not None)
    assert age == 72.0 and age < guard <= age + e0 * step
    # ... carried up, away from their floor, the lobby.
    assert [g for g, on in enumerate(state.cars[0].car_calls) if on] == [0]
    assert 0 < state.cars[0].position < 9
    # Car 1, holding floor 0's stop, is not free to take it.
    assert shield.floors[0].car == 1

    forced = shield.forced(state, base)
    assert shield.floors[9].car == 2, "floor 9's stop moved to car 0, whose riders turn it back"
    assert forced[2][0] == 9 and forced[2][1] == SERVICE  # the shield drives car 2 to floor 9
    assert 0 not in forced or forced[0][1] != SERVICE  # car 0 not given the stop's drive
    assert 0 not in forced or forced[0][1] != RIDE  # (and not yet turned back by the ride guard)


def test_a_car_standing_at_a_floor_counts_one_more_arrival_before_it_leaves():
    """The trace of 617002385 (tests/cases/10x3-turn_at_floors-pattern-617002385.json, 76 s): car 1,
    committed to floor 1's up call, stands empty at the lobby with its doors open after delivering
    its rider; the lobby's up queue is 7, capacity 8. Counted as it stands the queue leaves a place
    for the call, so a plain run would do; but passengers arrive before cars move, one more came,
    the car left full and floor 1 went 94 s without a stop. The drive to floor 1 runs express."""
    waiting = [(T - 10, 1, UP, 5)] + [(T - 9 + i, 0, UP, 3 + i % 6) for i in range(7)]
    tpf = CONFIG.ticks_per_floor
    cars = [(0, IDLE, 1, True, []),  # at the lobby, doors open, empty
            (6 * tpf, UP, 0, False, [8]), (9 * tpf, DOWN, 0, False, [0])]
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    shield.observe(state)
    call = shield.calls[(1, UP)] = Commitment(1, UP, 0, T - 10, state.time_s, "test")
    car = state.cars[0]
    assert car.at_floor and car.doors_open and car.load == 0 and state.waiting[0] == 7
    slack = shield._budget(state, call) - shield.settings.guard_margin_s
    assert slack > 40  # time enough for a plain run: only the room decides
    assert needs_express(state, CONFIG, call, 1, slack, True)
    # With one place more in the queue's favour (6 waiting) a plain run still leaves room.
    fewer = Building.from_snapshot(CONFIG, T, cars, waiting[:-1]).state()
    assert not needs_express(fewer, CONFIG, call, 1, slack, True)


def test_an_idle_car_is_not_given_a_call_early_where_it_is_a_floors_last_free_car():
    """The trace of 590000315 (tests/cases/10x3-fixed-pattern-590000315.json, 56 s): cars 1 and 2,
    empty, parked at the lobby (doors open) and told to stay; car 0, empty at 6 going up, holds
    floor 8's down call. Floor 1's down queue has waited 36 s without a stop, past its service
    guard, and nobody holds its stop; the down calls at 7 (36 s) and 9 (32 s), past the idle guard
    and under the call guard, are served by no car's route. Car 1 is given call 7 early; car 2,
    then the last free car able to stop at floor 1 in time, is not given call 9 but kept for floor
    1 (before the rule both cars were given those calls in one step, and floor 1 waited for a car
    back from the top: 92 s without a stop). Floor 3's queue is left out."""
    tpf = CONFIG.ticks_per_floor
    now = 28  # the trace's step; its arrivals, moved to the snapshot's step T
    waiting = [(T - now + a, f, d, g) for a, f, d, g in
               [(0, 8, DOWN, 0), (10, 1, DOWN, 0), (10, 7, DOWN, 0), (12, 9, DOWN, 0), (16, 9, DOWN, 0),
                (26, 8, DOWN, 0)]]
    cars = [(6 * tpf, UP, 0, False, []),  # car 0 at 6 going up, empty
            (0, UP, 0, True, []),         # cars 1 and 2 at the lobby, empty, doors open
            (0, UP, 0, True, [])]
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    shield.calls[(8, DOWN)] = Commitment(8, DOWN, 0, T - now, state.time_s, "test")
    base = [0, 0, 0]  # the policy's targets at that step
    s, step, margin, interval = shield.settings, state.step_s, shield.settings.guard_margin_s, shield.service_interval_s

    # Cars 1 and 2 idle: empty, at a floor, told to stay there; car 0 busy with its call.
    assert all(state.cars[i].load == 0 and state.cars[i].at_floor and base[i] == state.cars[i].position
               for i in (1, 2))
    assert [k.car for k in shield.commitments()] == [0]
    # Calls 7 and 9: past the idle guard, under the call guard, on no car's route.
    assert [(f, w) for f, d, w in state.hall_calls() if f in (7, 9)] == [(7, 36.0), (9, 32.0)]
    assert s.idle_guard_s <= 32.0 and 36.0 < shield.guard_s
    assert all(route_eta(state, CONFIG, i, base[i], f, DOWN) is None for i in range(3) for f in (7, 9))
    # Floor 1: past its service guard, uncovered; cars 1 and 2 the free cars able to stop there in
    # time (its call is not one for an idle car: car 0's controller route down to the lobby passes it).
    assert route_eta(state, CONFIG, 0, base[0], 1, DOWN) is not None
    gap = shield._floor_gap(state, 1)
    assert gap == 36.0 and gap >= shield.service_guard_s
    assert 1 not in shield.floors and (1, DOWN) not in shield.calls
    for i in (1, 2):
        assert shield._able(state, i, 1)
        assert gap + eta_steps(state, CONFIG, i, 1, IDLE, shield.promise.express) * step + margin < interval

    shield.plan(state, base)
    assert shield.calls[(7, DOWN)].car == 1
    assert (9, DOWN) not in shield.calls, "call 9 given to car 2, floor 1's last free car"
    assert all(k.car != 2 for k in shield.calls.values())
    assert shield.floors[1].car == 2  # kept for floor 1, committed in the same plan


def test_a_kept_route_to_a_call_runs_express_where_its_sweep_would_fill_before_a_later_stop():
    """The trace of 590000288 (tests/cases/10x3-abandon_before_guard-pattern-590000288.json, 86 s):
    car 2, doors open at floor 9 turning down, five riders (for the lobby, 6 and 7), holds floor
    6's stop (34 s) and floor 5's (42 s), both past their service guard, and floor 7's down call
    (56 s), on its way; the controller sends it straight to 7, in time, on a route floor 8's queue
    of 2 cannot fill (`_follows`): the shield keeps that target. needs_express alone says a plain
    run will do, but a plain car stops for floor 8's queue, fills at 7 and 6 and passes floor 5
    full (before the rule: 104 s without a stop). The kept route runs express (`_sweep_room`)."""
    tpf = CONFIG.ticks_per_floor
    now = 43  # the trace's step; its arrivals, moved to the snapshot's step T
    a = T - now
    waiting = sorted([(a + t, f, d, g) for t, f, d, g in
                      [(30, 1, DOWN, 0), (40, 2, DOWN, 0), (42, 2, DOWN, 0), (40, 3, UP, 4), (25, 3, DOWN, 2),
                       (42, 3, DOWN, 0), (22, 5, DOWN, 0), (37, 5, DOWN, 0), (39, 5, DOWN, 0), (26, 6, DOWN, 0),
                       (41, 6, DOWN, 0), (15, 7, DOWN, 0), (40, 7, DOWN, 0), (11, 8, DOWN, 0), (34, 8, DOWN, 0)]],
                     key=lambda p: p[0])
    cars = [(8, UP, 0, False, []),                         # car 0 at 4 going up, empty
            (5, UP, 0, False, []),                         # car 1 at 2.5 going up, empty
            (9 * tpf, DOWN, 0, True, [0, 7, 6, 0, 6])]     # car 2 at 9, doors open, five riders
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    # The trace's commitments at that step.
    shield.calls[(8, DOWN)] = Commitment(8, DOWN, 0, a + 11, state.time_s, "test")
    shield.floors[7] = Commitment(7, IDLE, 1, T, state.time_s, "test")
    shield.floors[3] = Commitment(3, IDLE, 1, T, state.time_s, "test")
    shield.floors[6] = Commitment(6, IDLE, 2, T, state.time_s, "test")
    shield.floors[5] = Commitment(5, IDLE, 2, T, state.time_s, "test")
    call = shield.calls[(7, DOWN)] = Commitment(7, DOWN, 2, a + 15, state.time_s, "test")
    base = [8, 0, 7]  # the policy's targets: car 2 straight to floor 7
    car = state.cars[2]

    assert car.position == 9.0 and car.doors_open and car.load == 5
    assert [state.waiting[f] for f in (8, 7, 6, 5)] == [2, 2, 2, 3]
    # Its later stops past their guard; its call at 7 past the call guard.
    assert shield._floor_gap(state, 6) == 34.0 and shield._floor_gap(state, 5) == 42.0
    assert min(34.0, 42.0) >= shield.service_guard_s
    assert state.wait_down[7] == 56.0 >= shield.guard_s
    # The controller's route to 7 is kept (in time, not filled on the way to 7) ...
    assert shield._follows(state, 2, call, base)
    # ... and needs_express alone lets it run plain.
    assert not needs_express(state, CONFIG, call, 7, shield._budget(state, call) - shield.settings.guard_margin_s, True)
    # Boarding floor 8's queue on the way leaves no room at floor 5; skipping it does.
    assert not room_along(state, car, [8, 7, 6, 5], DOWN)
    assert room_along(state, car, [7, 6, 5], DOWN)

    target, _rule, _why, express = shield.forced(state, base)[2]
    assert target == base[2] == 7  # the controller's route kept
    assert express, "the kept route to 7 runs plain and fills before floor 5"
    assert shield.calls[(7, DOWN)].car == 2 and shield.floors[5].car == 2


def test_a_stop_on_a_committed_cars_way_counts_one_more_arrival_at_it():
    """The trace of 590001981 (tests/cases/10x3-turn_at_floors-pattern-590001981.json, 200 s): car
    0, at floor 8 going down with five riders for the lobby, is just committed to floor 4's down
    call (1 waiting); car 2 (at 7.5 going down, riders for 7, 6 and the lobby) holds floor 5's
    down call, car 1 (8.5, empty, going down) floor 1's stop. Floor 6's down queue of 2 has gone
    26 s without a stop, past its service guard, and car 0's drive to 4 passes it, soonest there:
    5 + 2 leave one place at floor 4 as the queue stands. But the queue grows while the doors
    stand open: a third came at floor 6, the car left full and passed floor 4 (108 s without a
    stop). `_along` counts one more at the stop it adds: car 0 does not take floor 6's stop (car
    2, stopping at 6 for its rider on its way to floor 5, does)."""
    tpf = CONFIG.ticks_per_floor
    cars = [(8 * tpf, DOWN, 0, False, [0] * 5),   # car 0 at 8 going down, five riders for the lobby
            (17, DOWN, 0, False, []),             # car 1 at 8.5 going down, empty
            (15, DOWN, 0, False, [0, 6, 7])]      # car 2 at 7.5 going down, riders for 0, 6, 7
    waiting = [(68, 5, DOWN, 0), (72, 4, DOWN, 0), (79, 5, DOWN, 0), (80, 6, DOWN, 0), (81, 1, DOWN, 0),
               (83, 5, DOWN, 0), (83, 6, DOWN, 0), (92, 2, DOWN, 0), (97, 2, DOWN, 0), (97, 7, DOWN, 0)]
    state = Building.from_snapshot(CONFIG, T, cars, waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    shield._last_service[6] = state.time_s - 26  # floor 6's last stop with room, as in the trace
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 2, 68, state.time_s - 10, "test")
    shield.calls[(4, DOWN)] = Commitment(4, DOWN, 0, 72, state.time_s, "test")
    shield.floors[1] = Commitment(1, IDLE, 1, T, state.time_s, "test")
    car = state.cars[0]
    gap = shield._floor_gap(state, 6)

    assert car.position == 8.0 and car.direction == DOWN and car.load == 5
    assert [state.waiting[f] for f in (6, 5, 4)] == [2, 3, 1] and state.hall_down[6]
    assert gap == 26.0 and gap >= shield.service_guard_s and 6 not in shield.floors
    assert drive_target(state, shield.calls[(4, DOWN)]) == 4  # car 0's drive to 4 passes floor 6
    # As the queue stands, floor 6's 2 leave car 0 exactly one place at floor 4 ...
    assert car.load + state.waiting[6] == state.capacity - 1
    assert room_along(state, car, [4, 6], DOWN)
    # ... one more arrival at 6 while its doors stand open fills it before floor 4.
    assert not room_along(state, car, [4, 6], DOWN, arriving=6)
    # Car 0 is the soonest at floor 6 (car 2, later in car order, ties), and in time there.
    eta = {i: eta_steps(state, CONFIG, i, 6, IDLE, True) for i in range(3)}
    assert eta[0] == eta[2] < eta[1]
    assert gap + eta[0] * state.step_s + shield.settings.guard_margin_s < shield.service_interval_s
    # With one fewer waiting at floor 6 (room at 4 even after one more arrival) car 0 takes it:
    # only the room refuses it.
    fewer = copy.deepcopy(shield)
    fewer_state = Building.from_snapshot(CONFIG, T, cars, [w for w in waiting if w != (83, 6, DOWN, 0)]).state()
    assert room_along(fewer_state, fewer_state.cars[0], [4, 6], DOWN, arriving=6)
    assert fewer._along(fewer_state, 6, gap) == 0

    chosen = shield._along(state, 6, gap)
    assert chosen != 0, "floor 6's stop given to car 0, which fills there before its call at 4"
    assert chosen == 2  # as in the repaired trace: car 2, on its way to floor 5
