"""Session 13's repair of the commitment move in `Shield.forced` at 20 x 5 (not `strict`: every
call committed on arrival): another car whose own target serves the call in time takes the
commitment only if it is no later than the held car driven there itself. On a snapshot built
from its trace (docs/shield.md, "Session 13", item 9), with tests/shield_snapshots.py on the
20 x 5 building of tests/shield_sweep.py's `shape_config`."""

from __future__ import annotations

from liftshield.shield.commitments import Commitment, route_eta
from liftshield.sim.config import BuildingConfig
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
