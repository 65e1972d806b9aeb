"""The preemptive form of the shield: per car, the targets the shield would let through now."""

from __future__ import annotations

import numpy as np

from ..sim.config import BuildingConfig
from ..sim.dispatch.nearest import nearest_car_targets
from ..sim.state import BuildingState
from .records import FALLBACK_MODE
from .shield import Shield


def safe_actions(state: BuildingState, shield: Shield | None = None) -> np.ndarray:
    """Bool mask (n_cars, n_floors). A car driven by rules 3-5, or every car in fallback mode, has
    exactly one allowed floor; any other car may take any floor. Picking inside the mask avoids
    every per-car repair; only the building-wide backup-window check can still switch modes.
    Without a shield a fresh one is built from the snapshot (default speed and dwell assumed)."""
    if shield is None:
        shield = Shield(BuildingConfig(n_floors=state.n_floors, n_elevators=len(state.cars),
                                       capacity=state.capacity, step_s=state.step_s))
    shield.observe(state)
    # New commitments go to the car the fallback would send (the policy's choice is not known yet).
    shield.plan(state, nearest_car_targets(state))
    n, nf = len(state.cars), state.n_floors
    mask = np.ones((n, nf), dtype=bool)
    forced = {i: f for i, (f, _r, _w, _x) in shield.forced(state).items()}
    if shield.mode == FALLBACK_MODE and shield.settings.enable_fallback:
        forced = dict(enumerate(nearest_car_targets(state, forced)))
    for i, f in forced.items():
        mask[i] = False
        mask[i, f] = True
    return mask
