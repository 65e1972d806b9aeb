"""Session 17's repairs for tall buildings (20 floors: every call committed on arrival, committed
cars express, stacks): a stacked car delivering first boards nobody, a floor with both ways lit
is split when a stack counts its room, and a rider bound beyond a call on the same way is not
carried away. Each from the trace it came from (docs/shield.md, "Session 17")."""

from __future__ import annotations

import math

from liftshield.shield import Shield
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
