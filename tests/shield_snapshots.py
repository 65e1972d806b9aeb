"""Snapshots for the shield's rule tests (one rule each, from the trace it came from): a building
built at one step from its cars and waiting passengers (`Building.from_snapshot`), observed by a
fresh shield, on the default building (10 floors, 3 cars, capacity 8: a `strict` one) unless
told otherwise."""

from __future__ import annotations

from liftshield.shield import Shield
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig

CONFIG = BuildingConfig()  # 10 floors, 3 cars, capacity 8
T = 100  # the snapshot's step: 2 s a step, so a passenger arrived at step T - 29 has waited 58 s


def snapshot_shield(cars, waiting, config: BuildingConfig = CONFIG, step: int = T, strict: bool = True,
                    settings=None):
    """cars: (floor, direction, rider destinations) for each car (a floor may be a tick's
    fraction); waiting: (arrival step, floor, direction, destination). The shield has observed
    the snapshot, taken at `step`; `strict`: what the building's promise makes it (asserted);
    `settings`: its ShieldConfig (default the defaults)."""
    tpf = config.ticks_per_floor
    state = Building.from_snapshot(config, step, [(round(f * tpf), d, 0, False, list(r)) for f, d, r in cars],
                                   waiting).state()
    shield = Shield(config, settings)
    assert shield.strict == strict
    shield.observe(state)
    return shield, state
