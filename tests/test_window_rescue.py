"""Session 16's rescue (`Shield._rescue`, 20 floors): a call its car would board late moves to
another car where the backup window predicts a shorter worst wait, swapping with the call that
car holds."""

from __future__ import annotations

import math

import pytest

from liftshield.shield import Shield
from liftshield.shield import shield as shield_module
from liftshield.shield.commitments import Commitment
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.state import DOWN, IDLE
from tests.shield_snapshots import T

# Two cars at 20 floors: every car committed, as at a rush, with the tall building's rules
# (every call committed on arrival, committed cars express, stacks and the rescue).
CONFIG = BuildingConfig(n_floors=20, n_elevators=2)
PARKED = [2, 14]  # the controller keeps both cars where they stand


def _crossed(age15: int):
    """Car 0 parked at floor 2 holds floor 15's down call (`age15` steps old); car 1 parked at 14
    holds floor 3's (5 steps old). Each car is one floor from the other's call."""
    tpf = CONFIG.ticks_per_floor
    cars = [(2 * tpf, IDLE, 0, False, []), (14 * tpf, IDLE, 0, False, [])]
    b = Building.from_snapshot(CONFIG, T, cars, sorted([(T - age15, 15, DOWN, 0), (T - 5, 3, DOWN, 0)]))
    shield = Shield(CONFIG)
    assert shield.stacking and shield.promise.commit_at_call and shield.promise.express
    state = b.state()
    shield.observe(state)
    shield.calls[(15, DOWN)] = Commitment(15, DOWN, 0, T - age15, state.time_s, "test")
    shield.calls[(3, DOWN)] = Commitment(3, DOWN, 1, T - 5, state.time_s, "test")
    return shield, b


def _run(shield: Shield, b: Building, steps: int = 60) -> dict[int, float]:
    for _ in range(steps):
        b.step(shield.filter(b.state(), PARKED).targets)
    return {p.origin: (p.board - p.arrival) * CONFIG.step_s for p in b.passengers if p.board >= 0}


def test_a_late_call_swaps_onto_the_car_the_window_says_boards_it_in_time(monkeypatch):
    """Floor 15's call has waited 96 s: car 0, 13 floors off, would board it at 148 s, and no car
    is free to take it (the plan's late move needs one). The window predicts the swap (car 1 up
    one floor to 15, car 0 down one floor to 3) better by far, and the shield makes it at once:
    both board within the bound. Without the rescue the call waits 146 s."""
    shield, b = _crossed(age15=48)
    first = shield.filter(b.state(), PARKED)
    assert shield.calls[(15, DOWN)].car == 1 and shield.calls[(3, DOWN)].car == 0
    assert first.targets == [3, 15]
    assert all("rescued by the window" in r.reason for r in first.interventions)
    waits = _run(shield, b)
    assert waits[15] <= shield.max_wait_s and waits[3] <= shield.max_wait_s

    monkeypatch.setattr(shield_module, "RESCUE_GAIN_S", math.inf)  # the rule off
    shield, b = _crossed(age15=48)
    waits = _run(shield, b)
    assert waits[15] > shield.max_wait_s


@pytest.mark.parametrize("age15", [5, 20])
def test_no_move_while_every_call_is_in_time(age15):
    """The same crossing with floor 15's call young: car 0 still boards it in time, so the table
    stands as the shield made it (the rescue acts on a late call, not on a better plan)."""
    shield, b = _crossed(age15=age15)
    first = shield.filter(b.state(), PARKED)
    assert shield.calls[(15, DOWN)].car == 0 and shield.calls[(3, DOWN)].car == 1
    assert not any("rescued" in r.reason for r in first.interventions)

