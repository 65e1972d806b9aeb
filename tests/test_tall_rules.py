"""Session 17's repairs for tall buildings (20 floors: every call committed on arrival, committed
cars express, stacks): a stacked car delivering first boards nobody, a floor with both ways lit
is split when a stack counts its room, and a rider bound beyond a call on the same way is not
carried away. Each from the trace it came from (docs/shield.md, "Session 17")."""

from __future__ import annotations

import math

from liftshield.shield import Shield, ShieldConfig
from liftshield.shield.commitments import Commitment, room_on_sweep
from liftshield.shield.shield import _carries_away
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.state import DOWN, IDLE, UP
from tests.shield_snapshots import T, snapshot_shield

CONFIG = BuildingConfig(n_floors=20, n_elevators=2)


def _delivering(monkeypatch=None):
    """One car at 20 floors, near the top with a rider for floor 9, holding the up calls at 12 and
    14 (a stack); a down passenger waits at 9. The controller keeps sending it to the top.
    -> whom the car boarded at floor 9, the waits of 12 and 14 (s), the first decision."""
    config = BuildingConfig(n_floors=20, n_elevators=1)
    tpf = config.ticks_per_floor
    waiting = [(T - 3, 9, DOWN, 0), (T - 2, 12, UP, 19), (T - 2, 14, UP, 19)]
    b = Building.from_snapshot(config, T, [(18 * tpf, DOWN, 0, False, [9])], waiting)
    shield, state = snapshot_shield([(18, DOWN, [9])], waiting, config, strict=False)
    assert shield.stacking
    shield.calls.clear()
    for f in (12, 14):
        shield.calls[(f, UP)] = Commitment(f, UP, 0, T - 2, state.time_s, "test")
    first = shield.filter(b.state(), [18])
    boarded_at_9 = False
    for _ in range(60):
        b.step(shield.filter(b.state(), [18]).targets)
        boarded_at_9 |= any(p.pid >= 0 and p.origin == 9 for p in b.cars[0].riders)
    waits = {p.origin: (p.board - p.arrival) * config.step_s for p in b.passengers if p.board >= 0}
    return boarded_at_9, waits, first, shield


def test_a_stacked_car_delivering_first_boards_nobody_on_the_way(monkeypatch):
    """The stacked car delivers its rider first, express, and at floor 9 boards nobody: floor 9's
    down queue would take it to the lobby first (seen: the call at 14 then waited 138 s). With
    boarding allowed there (the rule off) it does, and 12 and 14 wait for the trip down."""
    boarded_at_9, waits, first, shield = _delivering()
    assert first.targets[0] == 9 and 0 in first.targets.deliver
    assert not boarded_at_9
    assert waits[12] <= 60 and waits[14] <= 70
    monkeypatch.setattr(Shield, "_deliver_first", lambda self, state, j, to: None)
    boarded_at_9, waits, _first, _shield = _delivering()
    assert boarded_at_9 and waits.get(12, math.inf) > 100, waits


def test_a_stack_counts_only_its_way_of_a_floor_with_both_ways_lit():
    """Five wait at floor 7, both buttons lit: a car with one rider stacking the down calls at 19
    (two waiting) and 7 has room for its share of floor 7 (2 of 5, the backup window's split),
    not for all five; with only the down button lit all five count."""
    both = [(T - 5, 7, UP, 12)] * 3 + [(T - 5, 7, DOWN, 0)] * 2 + [(T - 2, 19, DOWN, 0)] * 2
    _shield, state = snapshot_shield([(15.5, DOWN, [0]), (0, IDLE, [])], both, CONFIG, strict=False)
    car = state.cars[0]
    assert state.waiting[7] == 5 and state.hall_up[7] and state.hall_down[7]
    assert room_on_sweep(state, car, [19, 7], DOWN, [0.0, 0.0])
    down = [(T - 5, 7, DOWN, 0)] * 5 + [(T - 2, 19, DOWN, 0)] * 2
    _shield, state = snapshot_shield([(15.5, DOWN, [0]), (0, IDLE, [])], down, CONFIG, strict=False)
    assert not room_on_sweep(state, state.cars[0], [19, 7], DOWN, [0.0, 0.0])


def test_a_rider_beyond_the_floor_on_the_same_way_is_not_carried_away():
    """A car at 12 with a rider for the lobby is driven toward him on its way to floor 1, and away
    from him on its way to 18; a rider for 11 in a car at 8 is the other way round."""
    _shield, state = snapshot_shield([(12, DOWN, [0]), (8, UP, [11])], [], CONFIG, strict=False)
    lobby, eleven = state.cars
    assert not _carries_away(lobby, 1) and _carries_away(lobby, 18)
    assert not _carries_away(eleven, 18) and _carries_away(eleven, 1)
    assert not _carries_away(eleven, 11) and _carries_away(eleven, 8)


def test_no_stack_behind_a_car_running_on_to_its_calls():
    """Car 0 runs up from floor 7, empty, to the up call at 18 it holds. The up call at 10 lies
    on that sweep and joins its stack; the up call at 4, behind it, does not, though a sweep
    from 4 would board both in time: each call taken behind a running car turns it back, and
    the riders it boards there stop it on the way (seen: up calls at 4, 5 and 10 taken behind a
    car bound for 18, one after another, and 18 waited 170 s)."""
    cars = [(7, UP, []), (0, IDLE, [])]
    waiting = [(T - 2, 18, UP, 19), (T - 1, 10, UP, 12), (T - 1, 4, UP, 6)]
    shield, state = snapshot_shield(cars, waiting, CONFIG, strict=False)
    shield.calls.clear()
    shield.calls[(18, UP)] = Commitment(18, UP, 0, T - 2, state.time_s, "test")
    ahead = Commitment(10, UP, -1, T - 1, state.time_s, "")
    behind = Commitment(4, UP, -1, T - 1, state.time_s, "")
    assert shield._stack_on(state, ahead, None, busy=set()) == 0
    assert shield._stack_on(state, behind, None, busy=set()) is None
    etas = shield._sweep_etas(state, 0, shield._sweep_order([shield.calls[(18, UP)], behind]))
    assert all(t * state.step_s + shield.settings.guard_margin_s < shield.max_wait_s - 4 for t in etas)
    shield.calls[(18, UP)].car = 1  # not running on to it: car 0 holds nothing, car 1 stands
    assert shield._stack_on(state, behind, None, busy=set()) == 1


def _kept_route(queues: int, base: int):
    """Car 0 at floor 12 running down with two riders for the lobby holds floor 5's young down
    call; `queues` wait to go down at each of floors 8, 7 and 6. The controller sends it to
    `base`. -> what the shield's drives make of it (rules 3-5)."""
    waiting = sorted([(T - 1, 5, DOWN, 0)] + [(T - 2, f, DOWN, 0) for f in (8, 7, 6) for _ in range(queues)])
    shield, state = snapshot_shield([(12, DOWN, [0, 0]), (19, IDLE, [])], waiting, CONFIG, strict=False)
    shield.calls.clear()
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 0, T - 1, state.time_s, "test")
    return shield.forced(state, [base, 19])[0]


def test_a_kept_route_the_queues_before_the_call_could_fill_runs_express_to_it():
    """Kept on the controller's run through the call (to the lobby), a plain car boards the
    queues at 8, 7 and 6 first: with three at each it would pass floor 5 full (seen: 136 s). The
    shield sends it to 5 express instead; sent to 5 itself, it keeps that target, express. With
    one at each there is room, and the controller's run stays as it is, plain."""
    to, _rule, _why, express = _kept_route(queues=3, base=0)
    assert (to, express) == (5, True)
    to, _rule, _why, express = _kept_route(queues=3, base=5)
    assert (to, express) == (5, True)
    to, _rule, _why, express = _kept_route(queues=1, base=0)
    assert (to, express) == (0, False)


def test_the_rescue_moves_no_call_to_a_car_the_ride_guard_will_turn_back(monkeypatch):
    """Floor 15's late call and floor 3's, crossed (tests/test_window_rescue.py): the swap puts
    15 on car 1, one floor below it. With car 1 carrying a rider for floor 3 aboard for 96 s,
    the drive up to 15 takes him away and the ride guard (100 s) turns the car back to him first,
    which the window does not model: no swap, even where car 1's ETA beats car 0's (here by
    construction: seen, a car three floors below its call, estimated far sooner than the held
    car, turned back at once; 124 s). Without the rider the swap is made."""
    from tests.test_window_rescue import PARKED, _crossed

    def first_decision(rider: bool):
        shield, b = _crossed(age15=48)
        if rider:
            b.cars[1].riders.append(type(b.passengers[0])(-1, 3, 3, T))  # a rider for floor 3
        state = b.state()
        shield.observe(state)
        if rider:
            shield._call_since[1][3] = state.time_s - 96
            assert shield._rides_out(state, 1, 15, 2)
        # Car 1 far sooner at 15 whatever the round trip: only the ride guard stands between.
        monkeypatch.setattr(shield, "_eta", lambda state, i, f, d: 2 if (i, f) == (1, 15) else 200)
        first = shield.filter(state, PARKED)
        return shield, first

    shield, first = first_decision(rider=True)
    assert shield.calls[(15, DOWN)].car == 0
    assert not any("rescued by the window" in r.reason for r in first.interventions)
    shield, first = first_decision(rider=False)
    assert shield.calls[(15, DOWN)].car == 1


def _evening_up_call(settings=None):
    """Two cars at 20 floors, both committed, as at an evening rush: car 0 runs up empty from
    floor 6 to the down calls it holds at 16 and 13; car 1 stands at the top holding floor 2's
    down call. An up call at 10 (for 12) lights up. -> the shield, the building, the waits after
    60 steps (the controller keeps car 0 on its run to 16 and car 1 on its way to 2)."""
    tpf = CONFIG.ticks_per_floor
    cars = [(6 * tpf, UP, 0, False, []), (19 * tpf, IDLE, 0, False, [])]
    waiting = sorted([(T - 3, 16, DOWN, 0), (T - 3, 13, DOWN, 0), (T - 8, 2, DOWN, 0), (T, 10, UP, 12)])
    b = Building.from_snapshot(CONFIG, T, cars, waiting)
    shield, state = snapshot_shield([(6, UP, []), (19, IDLE, [])], waiting, CONFIG, strict=False,
                                    settings=settings)
    shield.calls.clear()
    for f, j, age in ((16, 0, 3), (13, 0, 3), (2, 1, 8)):
        shield.calls[(f, DOWN)] = Commitment(f, DOWN, j, T - age, state.time_s, "test")
    first = shield.filter(b.state(), [16, 2])
    for _ in range(60):
        b.step(shield.filter(b.state(), [16, 2]).targets)
    waits = {p.origin: (p.board - p.arrival) * CONFIG.step_s for p in b.passengers if p.board >= 0}
    return shield, first, waits


def test_an_up_call_on_a_cars_way_up_to_its_down_calls_is_picked_up(monkeypatch):
    """Every car holds calls of the other way, so no stack takes the up call at 10 (seen: an up
    call at 15 uncommitted 48 s while two empty cars ran up past it, then 148 s). Car 0 runs up
    through 10 to its calls: it picks the call up on the way (driven there express, serving up),
    takes the rider to 12 and sweeps down through 16 and 13, every call in time. Without the
    pickup the call waits for a car to free up: 34 s here against 14 s, where the backup window
    predicts with nearest-car (session 24's `window_plan="nearest"`, the window this rule was
    built against). Predicting with ETD's plan (the default since session 25) the call is
    boarded within 20 s without the pickup too (14 s; which rule serves it there is not traced)."""
    shield, first, waits = _evening_up_call()
    assert shield.calls.get((10, UP)) is None  # boarded and released
    assert first.targets[0] == 10 and 0 in first.targets.express and first.targets.ways.get(0) == UP
    assert waits[10] <= 20
    assert all(waits[f] <= shield.max_wait_s for f in (16, 13, 2))
    monkeypatch.setattr(Shield, "_pickup_on", lambda self, state, k, busy: None)
    _shield, first, waits = _evening_up_call(ShieldConfig(window_plan="nearest"))
    assert waits.get(10, math.inf) >= 30
    _shield, first, waits = _evening_up_call()
    assert waits[10] <= 20


def test_an_express_car_at_its_call_serves_the_calls_way():
    """Car 0, sent express from the lobby to the down call at 4 where an up queue waits too,
    serves the down way there (`Command.ways`): arriving going up it would board the up queue
    and leave with it (seen: 128 s)."""
    waiting = sorted([(T - 20, 4, DOWN, 0), (T - 5, 4, UP, 12), (T - 5, 4, UP, 15)])
    shield, state = snapshot_shield([(0, IDLE, []), (19, IDLE, [])], waiting, CONFIG, strict=False)
    shield.calls.clear()
    shield.calls[(4, DOWN)] = Commitment(4, DOWN, 0, T - 20, state.time_s, "test")
    shield.calls[(4, UP)] = Commitment(4, UP, 1, T - 5, state.time_s, "test")
    d = shield.filter(state, [19, 4])  # the controller turns both cars away
    assert d.targets[0] == 4 and 0 in d.targets.express
    assert d.targets.ways.get(0) == DOWN



def _kept_through_a_queue(waiting_at_1: int):
    """A car at 14 running down to the lobby with 4 riders for it, through lit down calls at 3
    and 2 (one waiting at each) and floor 1's down queue, whose call it holds; the controller
    keeps it on its run to the lobby. -> the shield's targets."""
    waiting = [(T - 3, 3, DOWN, 0), (T - 3, 2, DOWN, 0)] + [(T - 10, 1, DOWN, 0)] * waiting_at_1
    shield, state = snapshot_shield([(14, DOWN, [0] * 4), (19, IDLE, [])], waiting, CONFIG, strict=False)
    shield.calls.clear()
    shield.calls[(1, DOWN)] = Commitment(1, DOWN, 0, T - 10, state.time_s, "test")
    return shield.filter(state, [0, 19]).targets


def test_a_kept_route_needs_room_for_the_calls_whole_queue(monkeypatch):
    """Room for floor 1's oldest is not enough: with 6 of 8 places taken by the time it gets
    there, a queue of 2 leaves no place for one more (seen: one left behind waited 126 s). The
    car then runs express to floor 1; with one waiting there it keeps the controller's plain
    run, as it does with the rule off."""
    from liftshield.shield import commitments
    two = _kept_through_a_queue(2)
    assert two[0] == 1 and 0 in two.express
    one = _kept_through_a_queue(1)
    assert one[0] == 0 and 0 not in one.express
    plain = commitments.needs_express
    monkeypatch.setattr("liftshield.shield.shield.needs_express",
                        lambda *a, whole_queue=False, **kw: plain(*a, **kw))
    two = _kept_through_a_queue(2)
    assert two[0] == 0 and 0 not in two.express


def _ride_to_a_floor_short_of_the_call(monkeypatch, rule_on: bool):
    """A car at 12 running up with a rider for 16 aboard 110 s (rule 3 drives it there) holds
    floor 17's up call; a passenger for the lobby waits at 16. -> (whether the car boarded him,
    floor 17's wait in s or None)."""
    if not rule_on:
        monkeypatch.setattr(Shield, "_ride_for", lambda self, state, k, out: None)
    tpf = CONFIG.ticks_per_floor
    waiting = [(T - 2, 16, DOWN, 0), (T - 5, 17, UP, 19)]
    b = Building.from_snapshot(CONFIG, T, [(12 * tpf, UP, 0, False, [16]), (0, IDLE, 0, False, [])], waiting)
    shield, _state = snapshot_shield([(12, UP, [16]), (0, IDLE, [])], waiting, CONFIG, strict=False)
    shield._call_since[0][16] = b.state().time_s - 110  # aboard since before the snapshot
    shield.calls.clear()
    shield.calls[(17, UP)] = Commitment(17, UP, 0, T - 5, b.state().time_s, "test")
    boarded_16 = False
    for _ in range(40):
        b.step(shield.filter(b.state(), [16, 0]).targets)
        if any(p.origin == 17 for p in b.cars[0].riders):
            break  # 17 served: what it does next is another question
        boarded_16 |= any(p.pid >= 0 and p.origin == 16 for p in b.cars[0].riders)
    waits = {p.origin: (p.board - p.arrival) * CONFIG.step_s for p in b.passengers if p.board >= 0}
    return boarded_16, waits.get(17)


def test_a_ride_bound_drive_of_a_committed_car_serves_the_calls_way(monkeypatch):
    """Rule 3's drive to the rider's floor, short of the car's call, is express serving the call's
    way there: the car boards nobody for the lobby at 16 and takes floor 17 next. Plain (the rule
    off) it boards him, and 17 waits for the trip down and back."""
    boarded_16, wait_17 = _ride_to_a_floor_short_of_the_call(monkeypatch, True)
    assert not boarded_16 and wait_17 is not None and wait_17 <= 40
    boarded_16, wait_17 = _ride_to_a_floor_short_of_the_call(monkeypatch, False)
    assert boarded_16 and (wait_17 is None or wait_17 > 60)


def _ride_through_the_call(monkeypatch, rule_on: bool):
    """A car at 9 running down with 7 riders for the lobby, the oldest aboard 110 s (rule 3
    drives it there), holds floor 5's down call; one more waits at 6, down. -> the wait (s) of
    floor 5's passenger when car 0 boards him, None if it does not within 40 steps."""
    if not rule_on:
        monkeypatch.setattr(Shield, "_ride_for", lambda self, state, k, out: None)
    tpf = CONFIG.ticks_per_floor
    waiting = [(T - 20, 5, DOWN, 0), (T - 2, 6, DOWN, 0)]
    b = Building.from_snapshot(CONFIG, T, [(9 * tpf, DOWN, 0, False, [0] * 7), (19 * tpf, IDLE, 0, False, [])],
                               waiting)
    shield, _state = snapshot_shield([(9, DOWN, [0] * 7), (19, IDLE, [])], waiting, CONFIG, strict=False)
    shield._call_since[0][0] = b.state().time_s - 110  # aboard since before the snapshot
    shield.calls.clear()
    shield.calls[(5, DOWN)] = Commitment(5, DOWN, 0, T - 20, b.state().time_s, "test")
    for _ in range(40):
        b.step(shield.filter(b.state(), [0, 19]).targets)
        five = [p for p in b.cars[0].riders if p.pid >= 0 and p.origin == 5]
        if five:
            return (five[0].board - five[0].arrival) * CONFIG.step_s
    return None


def test_a_ride_bound_drive_through_the_cars_call_stops_there_first(monkeypatch):
    """Rule 3 sends the car to the lobby through its call at 5, of the way it runs: it stops at 5
    first, express, and boards the call. Plain (the rule off) it stops for floor 6's queue, fills
    and passes 5 full, for the trip to the lobby and back (seen: 130 s)."""
    on = _ride_through_the_call(monkeypatch, True)
    assert on is not None and on <= 60, on
    off = _ride_through_the_call(monkeypatch, False)
    assert off is None or off > 80, off  # back from the lobby


# -- session 19: riders not carried away where the call can be kept without it ----------------

def _commit_among_carriers():
    """Two cars at 20 floors, both carrying riders down: car 0 at 15 with four for floors 0-3,
    car 1 at 10 with one for 9. A down call appears at 19; the controller sends each car to its
    riders. -> the car the call is committed to."""
    waiting = [(T - 1, 19, DOWN, 0)]
    shield, state = snapshot_shield([(15, DOWN, [0, 1, 2, 3]), (10, DOWN, [9])], waiting, CONFIG, strict=False)
    shield.filter(state, [3, 9])
    return shield.calls[(19, DOWN)].car


def test_a_call_goes_to_the_car_in_time_whose_riders_lose_least(monkeypatch):
    """Car 0 boards floor 19 soonest (8 steps) but takes four riders 4 floors up and back (64
    rider-steps); car 1 takes 18 steps and its one rider 9 floors up and back (36): the call goes
    to car 1, the fewer steps of waits and rides together. Counting only the ETA (the rule off)
    it goes to car 0."""
    assert _commit_among_carriers() == 1
    monkeypatch.setattr("liftshield.shield.shield.detour_steps", lambda *a: 0.0)
    assert _commit_among_carriers() == 0


def _drive_from_floor_3():
    """One car at floor 3 going down with a rider for the lobby; a down call appears at 19 and the
    controller keeps sending the car to the lobby. -> the first decision, the rider's trip and
    the call's wait (s)."""
    config = BuildingConfig(n_floors=20, n_elevators=1)
    tpf = config.ticks_per_floor
    waiting = [(T - 1, 19, DOWN, 0)]
    b = Building.from_snapshot(config, T, [(3 * tpf, DOWN, 0, False, [0])], waiting)
    shield = Shield(config)
    assert shield.stacking
    first = shield.filter(b.state(), [0])
    off = None  # the step the rider (restored aboard, no ledger entry) got off
    for _ in range(80):
        b.step(shield.filter(b.state(), [0]).targets)
        if off is None and not any(p.pid < 0 for p in b.cars[0].riders):
            off = b.t
    call = next(p for p in b.passengers if p.origin == 19)
    assert off is not None and call.board >= 0
    return first, (off - T) * config.step_s, (call.board - call.arrival) * config.step_s


def test_a_car_delivers_its_rider_first_where_the_call_stays_in_time(monkeypatch):
    """Driven straight up, the car boards floor 19 in about 64 s and its rider for the lobby rides
    16 floors up and back; delivering first (express, boarding nobody) boards the call in about
    90 s, within the 120 s bound, and the rider is off in seconds. The rule off: straight up."""
    first, trip, wait = _drive_from_floor_3()
    assert first.targets[0] == 0 and 0 in first.targets.express and 0 in first.targets.deliver
    assert trip <= 20 and wait <= 120 - 8, (trip, wait)
    monkeypatch.setattr("liftshield.shield.shield.detour_steps", lambda *a: 0.0)
    first, trip, wait = _drive_from_floor_3()
    assert first.targets[0] == 19 and trip > 100, (trip, wait)


def _lobby_queue(monkeypatch, rule_on: bool):
    """Twelve wait at the lobby to go up; car 0, empty at floor 6, is on its way down there, car 1
    stands empty at 12, where the controller keeps it. -> the first decision and the waits (s) of
    the twelve."""
    if not rule_on:
        monkeypatch.setattr(Shield, "_plan_overflow", lambda self, state, busy, out: None)
    tpf = CONFIG.ticks_per_floor
    waiting = [(T - 5, 0, UP, 15)] * 12
    b = Building.from_snapshot(CONFIG, T, [(6 * tpf, DOWN, 0, False, []), (12 * tpf, IDLE, 0, False, [])], waiting)
    shield = Shield(CONFIG)
    assert shield.stacking
    first = shield.filter(b.state(), [0, 12])
    for _ in range(80):
        b.step(shield.filter(b.state(), [0, 12]).targets)
    return first, sorted((p.board - p.arrival) * CONFIG.step_s for p in b.passengers if p.origin == 0)


def test_a_queue_longer_than_its_cars_room_gets_a_second_car(monkeypatch):
    """Car 0 has room for 8 of the 12: car 1 is sent down too, and the last four board it 60 s
    into their wait. Without the rule car 1 stays at 12 until car 0 has left the four behind,
    and they wait for its run down from there: 80 s."""
    first, waits = _lobby_queue(monkeypatch, True)
    assert first.targets[1] == 0
    assert len(waits) == 12 and waits[-1] <= 66, waits
    first, waits = _lobby_queue(monkeypatch, False)
    assert first.targets[1] == 12
    assert len(waits) < 12 or waits[-1] >= 76, waits


def test_in_fallback_mode_nearest_car_runs_alone_where_the_drives_do_not_help(monkeypatch):
    """Session 20 (docs/shield.md): the falsifier's fresh find 638001625, a white-box policy under
    lobby bursts, the shield in fallback mode throughout. Nearest-car alone keeps the promise on
    these arrivals; with the shield's drives of committed cars kept every step the oldest lobby
    passenger waited 124 s. Where the window predicts nearest-car alone no worse, it runs alone.
    Shown `before_stacking`: with `stack_before_away` this case holds either way (92 s)."""
    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = before_stacking(load_case(CASES / "20x5-white_box-bursts-638001625.json"))
    kept = run_case(case)
    assert kept.ok, kept.where
    monkeypatch.setattr(Shield, "_drives_help", lambda self, *a: True)
    always = run_case(case)
    assert not always.ok and always.max_wait_s > 120, always.max_wait_s


def before_stacking(case):
    """The case without `stack_before_away` (session 30). With it, the cases the rules of
    sessions 20-28 were traced on hold whether those rules run or not, so their teeth are shown
    on the shield they were built for (docs/shield.md, "Session 30")."""
    from dataclasses import replace

    return replace(case, shield={**case.shield, "stack_before_away": False})


def on_nearest_plan(case):
    """The case with nearest-car as fallback mode's plan (`fallback_plan="nearest"`), before
    `stack_before_away`. The rules of sessions 21-23 for plain steps were traced and repaired
    there; under session 24's ETD plan (the default at 20 x 5) their cases hold with or without
    them, so their teeth are shown on the plan they were built for."""
    from dataclasses import replace

    case = before_stacking(case)
    return replace(case, shield={**case.shield, "fallback_plan": "nearest"})


def test_in_fallback_mode_the_verdict_between_the_plans_does_not_flip_each_step():
    """Session 21 (docs/shield.md): the fresh find 640001905, a random policy under interfloor
    traffic, the shield in fallback mode. Taken afresh each step, `_drives_help`'s verdict flipped
    between nearest-car alone and the drives 52 times; the plans send cars opposite ways, so all
    five cars turned round between floors for 80 s and a lobby passenger waited 158 s. The verdict
    of the step before stands unless the other plan is predicted verdict_margin_s better."""
    from dataclasses import replace

    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = on_nearest_plan(load_case(CASES / "20x5-baseline-interfloor-640001905.json"))
    held = run_case(case)
    assert held.ok, held.where
    flipping = run_case(replace(case, shield={**case.shield, "verdict_margin_s": 0.0}))
    assert not flipping.ok and flipping.max_wait_s > 120, flipping.max_wait_s


def test_the_option_holds_a_flipped_verdict_for_its_dwell(monkeypatch):
    """`verdict_dwell_steps` (session 29): once `_drives_help`'s verdict flips it stands that many
    steps whatever the window predicts, then the margin rule decides again. On kept case 55638
    (ETD at the evening rush) the margin alone let it flip every few steps and a car with a lobby
    rider turned ten times in 80 s: 184 s, 88 s with a dwell of 5 (docs/shield.md)."""
    from types import SimpleNamespace

    from liftshield.falsify.scenarios import standard_config

    def verdicts(dwell: int, script: list[tuple[float, float]]) -> list[bool]:
        config = standard_config(20, 5)
        shield = Shield(config, ShieldConfig(verdict_dwell_steps=dwell))
        shield.filter(Building(config).reset(seed=1), [0] * 5)  # the monitors' windows filled once
        out = []
        for step, (driven, alone) in enumerate(script, start=10):
            def from_now(_state, _limit, _rates, keep):
                return SimpleNamespace(worst_wait_s=driven if keep == {"drives": 1} else alone)
            monkeypatch.setattr(shield, "_from_now", from_now)
            out.append(not shield._drives_help(SimpleNamespace(step=step), {"drives": 1}, {}))
        return out  # True: the fallback plan alone (a plain step)

    # plain first, the drives predicted far better on the next three steps, plain again after
    script = [(90, 60), (60, 90), (60, 90), (60, 90), (90, 60), (90, 60), (90, 60), (90, 60)]
    assert verdicts(0, script) == [True, False, False, False, True, True, True, True]
    assert verdicts(3, script) == [True, True, True, False, False, False, True, True]
    assert verdicts(0, script[:1] + [(60, 62)]) == [True, True]  # inside the margin: it stands


def test_the_steps_nearest_car_runs_alone_are_counted_in_the_dispatchers_stats():
    """`plain_steps` reaches the operator: ShieldedDispatcher.stats() (the controller's
    liftshield_controller_shield_plain_steps_total and status read it)."""
    from liftshield.falsify import judge
    from liftshield.falsify.case import load_case
    from liftshield.shield import ShieldConfig, ShieldedDispatcher
    from tests.test_falsify import CASES

    case = load_case(CASES / "20x5-baseline-interfloor-640001905.json")
    settings = ShieldConfig(**case.shield)
    config, building = judge.building_for(case)
    shielded = ShieldedDispatcher(judge.make_opponent(case, config, settings), config, settings)
    state = building.reset(case.seed)
    shielded.reset(case.seed)
    for _ in range(150):
        building.step(shielded.decide(state))
        state = building.state()
    stats = shielded.stats()
    assert 0 < stats["plain_steps"] <= stats["fallback_steps"], stats
    shielded.reset(case.seed)
    assert shielded.stats()["plain_steps"] == 0


def test_a_late_call_is_picked_up_by_a_car_running_its_way_to_its_stack(monkeypatch):
    """Session 21 (docs/shield.md): the fresh find 640002296 (a fixed policy under a second
    entrance). An up call at 14 was committed to a full car running down to the lobby, 106 s
    away; an empty car ran up past floor 14 to its down stack at 16 and boarded nobody there
    (express): 126 s. The window's rescue now also tries the pickup (`_pickup_on`) for a late call.
    Its teeth are shown where the window predicts with nearest-car (`window_plan="nearest"`, the
    window it was built against): predicting with ETD's plan (session 25) the case holds without
    the pickup too."""
    import sys
    from dataclasses import replace

    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = before_stacking(load_case(CASES / "20x5-fixed-second_entrance-640002296.json"))
    held = run_case(case)
    assert held.ok, held.where
    pickup_on = Shield._pickup_on

    def not_in_rescue(self, *a, **kw):
        return None if sys._getframe(1).f_code.co_name == "_rescue" else pickup_on(self, *a, **kw)

    on_nearest = replace(case, shield={**case.shield, "window_plan": "nearest"})
    assert run_case(on_nearest).ok
    monkeypatch.setattr(Shield, "_pickup_on", not_in_rescue)
    late = run_case(on_nearest)
    assert not late.ok and late.max_wait_s > 120, late.max_wait_s


def test_in_plain_steps_a_committed_car_is_not_filled_before_its_call(monkeypatch):
    """Session 22 (docs/shield.md): the fresh find 643002110 (a fixed policy under a second
    entrance, 130 s). In fallback mode's plain steps nearest-car ran alone, and a car committed
    to a call on its route stopped at every queue before it and arrived full. Such a car is now
    sent to its call first, express (`Shield._protected`); with that disabled the case breaks."""
    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = on_nearest_plan(load_case(CASES / "20x5-fixed-second_entrance-643002110.json"))
    held = run_case(case)
    assert held.ok, held.where
    monkeypatch.setattr(Shield, "_protected", lambda self, *a, **kw: {})
    late = run_case(case)
    assert not late.ok and late.max_wait_s > 120, late.max_wait_s


def test_in_plain_steps_a_committed_car_is_not_turned_back_short_of_its_call(monkeypatch):
    """Session 23 (docs/shield.md): the fresh find 644001657 (nearest-car itself as the policy,
    under bursts, 134 s). In plain steps nearest-car turned the car committed to floor 15's up
    call back at floor 9 for a down call, step after step. Such a car is now sent on to its call
    where the window predicts that better (`_turns_short`); with that disabled the case breaks."""
    import liftshield.shield.shield as shield_module
    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = on_nearest_plan(load_case(CASES / "20x5-baseline-bursts-644001657.json"))
    held = run_case(case)
    assert held.ok, held.where
    monkeypatch.setattr(shield_module, "_turns_short", lambda *a: False)
    late = run_case(case)
    assert not late.ok and late.max_wait_s > 120, late.max_wait_s


def test_a_call_is_not_moved_back_to_a_car_the_ride_guard_turns(monkeypatch):
    """Session 23: the fresh find 644000505 (white box under bursts, 128 s): floor 19's down call
    was moved by its ETA off a car whose riders the ride guard would take back first, and the
    same step moved back to it as the controller's target. `_follows` now refuses such a car at
    20 x 5 too (`_turned_by_guard`); with that disabled the case breaks."""
    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = on_nearest_plan(load_case(CASES / "20x5-white_box-bursts-644000505.json"))
    held = run_case(case)
    assert held.ok, held.where
    monkeypatch.setattr(Shield, "_turned_by_guard", lambda *a: False)  # as before: 10 x 3 only
    late = run_case(case)
    assert not late.ok and late.max_wait_s > 120, late.max_wait_s


def test_at_20x5_fallback_mode_runs_etds_plan_around_the_drives():
    """Session 24 (docs/shield.md, "The trusted fallback"): the fresh find 646000190 (calls
    abandoned before the guard, the evening rush), whose worst wait was spent wholly in fallback
    mode bar its first 10 steps. With nearest-car as the plan around the shield's drives a floor
    16 passenger waited 168 s; with ETD's plan (the default at 20 x 5) the case holds."""
    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = before_stacking(load_case(CASES / "20x5-abandon_before_guard-pattern-646000190.json"))
    held = run_case(case)
    assert held.ok, held.where
    nearest = run_case(on_nearest_plan(case))
    assert not nearest.ok and nearest.max_wait_s > 120, nearest.max_wait_s


def test_at_20x5_the_window_predicts_with_the_plan_that_runs():
    """Session 25 (docs/shield.md, "The trusted fallback"): fallback mode runs ETD's plan at 20 x 5,
    and the backup window predicts it with ETD too (`window_plan="auto"`), a copy per rollout.
    The fresh find 647001038 (a random policy, the evening rush) was judged with nearest-car's
    predictions while ETD ran: a passenger waited 150 s. With the plan that runs, it holds."""
    from dataclasses import replace

    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from tests.test_falsify import CASES

    case = before_stacking(load_case(CASES / "20x5-fixed-pattern-647001038.json"))
    held = run_case(case)
    assert held.ok, held.where
    nearest = run_case(replace(case, shield={**case.shield, "window_plan": "nearest"}))
    assert not nearest.ok and nearest.max_wait_s > 120, nearest.max_wait_s


def test_the_better_of_two_plans_is_an_option_that_repairs_a_find_etd_alone_does_not():
    """`fallback_plan="best"` (session 27, opt-in, docs/shield.md): each fallback step at 20 x 5
    runs whichever of ETD and nearest-car the window predicts better from now. The fresh find
    648002092 (nearest-car as the policy, the evening rush; open under the default) waits 122 s
    with ETD's plan in fallback mode; with the better of the two it holds. At 10 x 3 the option
    changes nothing: the plan there is nearest-car alone."""
    from dataclasses import replace

    from liftshield.falsify.case import load_case
    from liftshield.falsify.judge import run_case
    from liftshield.falsify.scenarios import standard_config
    from tests.test_falsify import CASES

    case = before_stacking(load_case(CASES / "20x5-baseline-pattern-648002092.json"))
    assert not run_case(case).ok
    best = run_case(replace(case, shield={**case.shield, "fallback_plan": "best"}))
    assert best.ok, best.where
    assert Shield(standard_config(10, 3), ShieldConfig(fallback_plan="best"))._etd is None


def test_the_option_hands_over_to_nearest_car_only_where_the_window_predicts_it_in_time(monkeypatch):
    """`fallback_plan="best"` (session 28): nearest-car takes over from ETD's plan only where the
    window predicts it verdict_margin_s better *and* within the limit. Where both plans are
    predicted late the choice is within the window's error, and ETD's plan (the default's) runs:
    kept case 627000577 waited 142 s when nearest-car was chosen there, 110 s on ETD's plan. Once
    chosen, nearest-car stands until ETD is predicted verdict_margin_s better."""
    from types import SimpleNamespace

    from liftshield.falsify.scenarios import standard_config
    from liftshield.sim.dispatch.nearest import nearest_car_targets

    config = standard_config(20, 5)
    shield = Shield(config, ShieldConfig(fallback_plan="best"))
    state = Building(config).reset(seed=1)
    shield.filter(state, [0] * 5)  # the monitors' windows filled once
    shield._waits.append(shield.settings.check_wait_s)
    limit = shield.wait_bound() - shield.settings.guard_margin_s

    def chosen(etd: float, near: float) -> bool:
        def check(_state, _first, _limit, _rates, plan, **_kw):
            return SimpleNamespace(worst_wait_s=near if plan is nearest_car_targets else etd)
        monkeypatch.setattr(shield.forward, "check", check)
        shield._choose_plan(state, None)
        return shield._nearest_now

    assert not chosen(etd=limit + 20, near=limit + 10)  # both late: ETD's plan stays
    assert not chosen(etd=limit, near=limit - 2)  # in time but not verdict_margin_s better
    assert chosen(etd=limit + 20, near=limit - 2)
    assert chosen(etd=limit + 20, near=limit + 10)  # stands, late or not
    assert not chosen(etd=limit + 5, near=limit + 10)


def test_the_fallback_plan_is_nearest_car_where_calls_do_not_stack():
    """ETD's plan is for 20 x 5 only: the default building and 50 x 10 keep nearest-car, as
    measured there; `fallback_plan="nearest"` keeps it at 20 x 5 too."""
    from liftshield.falsify.scenarios import standard_config

    assert Shield(standard_config(10, 3))._etd is None
    assert Shield(standard_config(50, 10))._etd is None
    assert Shield(standard_config(20, 5), ShieldConfig(fallback_plan="nearest"))._etd is None
    assert Shield(standard_config(20, 5))._etd is not None


# -- session 30: a young call stacked on a committed car's sweep before riders are carried away --

def _commit_beside_a_sweep(stack_first: bool) -> int:
    """Car 0, empty at floor 5 going up, boards a down call at 19 (committed first, the oldest);
    car 1 at 10 carries three riders down to floors 0-2. A down call at 16, 2 s old: car 1 is the
    only free car, in time, but turned up it carries its riders away; car 0's sweep down from 19
    boards 16 in time too. -> the car the call at 16 is committed to."""
    waiting = [(T - 2, 19, DOWN, 0), (T - 1, 16, DOWN, 0)]
    shield, state = snapshot_shield([(5, UP, []), (10, DOWN, [0, 1, 2])], waiting, CONFIG, strict=False,
                                    settings=ShieldConfig(stack_before_away=stack_first))
    shield.filter(state, [17, 0])
    assert shield.calls[(19, DOWN)].car == 0
    return shield.calls[(16, DOWN)].car


def test_a_young_call_goes_on_a_sweep_before_a_car_that_carries_riders_away():
    """`stack_before_away` (docs/shield.md, "Session 30"): traced on ETD's evening rush, a car going
    down with six riders for the lobby was turned up eight floors for a down call 2 s old and
    they rode 162 s. With the rule the call is stacked on the sweep of the car committed above
    it; without it, it goes to the car with the riders."""
    assert _commit_beside_a_sweep(True) == 0
    assert _commit_beside_a_sweep(False) == 1


def _held_call_after_steps(stack_first: bool) -> tuple[int, int]:
    """Car 0 at 12 going up with a rider for 19 holds a down call at 16 (in time, boarding it on
    the way back); car 1 at 13 going down with riders for 0 and 1 would board it sooner, turned up.
    The controller keeps both on their ways; three steps. -> (car holding it, car 1's target)."""
    tpf = CONFIG.ticks_per_floor
    b = Building.from_snapshot(CONFIG, T, [(12 * tpf, UP, 0, False, [19]), (13 * tpf, DOWN, 0, False, [0, 1])],
                               [(T - 1, 16, DOWN, 0)])
    shield = Shield(CONFIG, ShieldConfig(stack_before_away=stack_first))
    for _ in range(3):
        d = shield.filter(b.state(), [19, 0])
        b.step(d.targets)
    return shield.calls[(16, DOWN)].car, d.targets[1]


def test_a_call_held_in_time_is_not_moved_to_a_car_that_carries_riders_away():
    """The other half of `stack_before_away`: car 1's ETA is 26 s better, but its riders would ride
    three floors up and back while car 0 is in time; the call stays on car 0 and car 1 goes on
    down. The rule off: moved to car 1, turned up to 16."""
    assert _held_call_after_steps(True) == (0, 0)
    assert _held_call_after_steps(False) == (1, 16)
