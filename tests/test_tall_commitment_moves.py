"""Session 13's repair of the commitment move in `Shield.forced` at 20 x 5 (not `strict`: every
call committed on arrival): another car whose own target serves the call in time takes the
commitment only if it is no later than the held car driven there itself; and session 14's rule
in `Shield.plan`, that a call late on every free car leaves that car to a younger call on its
way there which only it boards in time (`Shield._on_way_call`). On snapshots built from (or
after) their traces (docs/shield.md, "Session 13", item 9), with tests/shield_snapshots.py on
the 20 x 5 building of tests/shield_sweep.py's `shape_config`."""

from __future__ import annotations

from liftshield.shield.commitments import Commitment, can_board, route_eta
from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch.nearest import nearest_car_targets
from liftshield.sim.state import DOWN, IDLE, UP
from tests.shield_snapshots import snapshot_shield

CONFIG = BuildingConfig().with_shape(20, 5)  # 20 floors, 5 cars, capacity 8 (shape_config((20, 5)))
T = 195  # the snapshot's step: 2 s a step, so a passenger arrived at step T - 22 has waited 44 s


def _shield(cars, waiting):
    """The 5 cars and the waiting passengers at step T, observed (`snapshot_shield`)."""
    return snapshot_shield(cars, waiting, CONFIG, T, strict=False)


def test_a_commitment_moves_only_to_a_car_no_later_than_its_own():
    """The trace of 20x5-white_box-second_entrance-560000256 at 390 s: floor 0's up call (44 s
    old) is committed to car 4, 2.5 floors above it on its way down, empty. The white-box
    controller sends car 4 up to 19 (away) and car 2, at 14.5 with a rider for 15, down to
    floor 0: a route that serves the call in time, but far later than car 4 driven there (so
    is car 3's, also sent to floor 0).
    Moved to car 2, the controller turned each new car away the next step and the call waited
    122 s. The commitment stays on car 4 and the shield drives car 4 to floor 0."""
    waiting = [(T - 22, 0, UP, 12), (T - 3, 0, UP, 9)]
    shield, state = _shield([(19, IDLE, []), (12, DOWN, []), (14.5, UP, [15]),
                             (11.5, UP, [13, 19]), (2.5, DOWN, [])], waiting)
    shield.calls[(0, UP)] = Commitment(0, UP, 4, T - 22, state.time_s, "test")
    base = [19, 19, 0, 0, 19]
    step, margin = state.step_s, shield.settings.guard_margin_s
    budget = shield._budget(state, shield.calls[(0, UP)])
    mine = shield._eta(state, 4, 0, UP)
    e2 = route_eta(state, CONFIG, 2, base[2], 0, UP, False)
    assert budget == 120 - 44
    assert route_eta(state, CONFIG, 4, base[4], 0, UP, False) is None  # car 4's own route leaves it
    assert e2 is not None and e2 * step + margin <= budget  # car 2's route serves the call in time
    assert e2 > mine  # ... but later than car 4 driven there itself
    e3 = route_eta(state, CONFIG, 3, base[3], 0, UP, False)
    assert e3 is not None and e3 * step + margin <= budget and e3 > mine  # car 3 likewise
    assert mine * step + margin <= budget
    forced = shield.forced(state, base)
    assert shield.calls[(0, UP)].car == 4
    assert forced[4][0] == 0
    assert 2 not in forced and 3 not in forced


def test_a_call_late_on_every_free_car_leaves_it_to_a_younger_call_on_its_way():
    """After 20x5-baseline-interfloor-614000354 (nearest-car as the policy): cars 0..3 each hold
    a young call near them; car 4, the only free car, goes up empty from floor 12, below floor
    17's up call (82 s old, uncommitted) and floor 19's down call (106 s old), the oldest.
    Late for 19 on any free car, the down call took car 4 and left 17's up call to wait for a car
    to free up (seen: 200 s). Car 4 is committed to 17's up call, which it boards in time, and
    the down call at 19 waits for the next car."""
    waiting = [(T - 53, 19, DOWN, 0), (T - 41, 17, UP, 19), (T - 5, 0, UP, 6), (T - 5, 7, UP, 12),
               (T - 5, 8, DOWN, 3), (T - 5, 13, DOWN, 1)]
    shield, state = _shield([(2, DOWN, []), (5, UP, []), (9, DOWN, []), (15, DOWN, []),
                             (12, UP, [])], waiting)
    for (f, d), i in {(0, UP): 0, (7, UP): 1, (8, DOWN): 2, (13, DOWN): 3}.items():
        shield.calls[(f, d)] = Commitment(f, d, i, T - 5, state.time_s, "test")
    base = nearest_car_targets(state)
    step, margin = state.step_s, shield.settings.guard_margin_s
    assert [(f, d, w) for f, d, w in state.hall_calls()][:2] == [(19, DOWN, 106), (17, UP, 82)]
    free = [i for i in range(5) if i not in {k.car for k in shield.commitments()}]
    assert free == [4]
    for (f, d), k in shield.calls.items():  # the held calls stay in time on their cars
        assert shield._eta(state, k.car, f, d) * step + margin <= shield._budget(state, k)
    late = Commitment(19, DOWN, 4, T - 53, state.time_s, "")
    e19, best = min((shield._eta(state, i, 19, DOWN), i) for i in free)
    assert best == 4 and e19 * step + margin > shield._budget(state, late)  # soonest free, late
    young = Commitment(17, UP, 4, T - 41, state.time_s, "")
    assert can_board(state.cars[4], 17, UP, state.capacity)
    assert shield._eta(state, 4, 17, UP) * step + margin <= shield._budget(state, young)  # in time
    assert (17, UP) not in shield.calls and (19, DOWN) not in shield.calls
    shield.plan(state, base)
    held = {(f, d): k.car for (f, d), k in shield.calls.items()}
    assert held.get((17, UP)) == 4, held
    assert held.get((19, DOWN)) != 4, held
    assert held == {(0, UP): 0, (7, UP): 1, (8, DOWN): 2, (13, DOWN): 3, (17, UP): 4}
