"""Snapshots for the shield's rule tests (one rule each, from the trace it came from): a building
built at one step from its cars and waiting passengers (`Building.from_snapshot`), observed by a
fresh shield on the default building (10 floors, 3 cars, capacity 8: a `strict` one)."""

from __future__ import annotations

from liftshield.shield import Shield
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig

CONFIG = BuildingConfig()  # 10 floors, 3 cars, capacity 8
T = 100  # the snapshot's step: 2 s a step, so a passenger arrived at step T - 29 has waited 58 s


def snapshot_shield(cars, waiting):
    """cars: (floor, direction, rider destinations) for each of the 3 cars; waiting:
    (arrival step, floor, direction, destination). The shield has observed the snapshot."""
    tpf = CONFIG.ticks_per_floor
    state = Building.from_snapshot(CONFIG, T, [(f * tpf, d, 0, False, list(r)) for f, d, r in cars],
                                   waiting).state()
    shield = Shield(CONFIG)
    assert shield.strict
    shield.observe(state)
    return shield, state
