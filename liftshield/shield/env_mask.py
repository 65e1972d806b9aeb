"""The shield's `safe_actions` as the action mask of the PettingZoo adapter (sim/adapters.py).

    env = LiftParallelEnv(config, traffic, action_mask=ShieldMask(config))
    obs, infos = env.reset(seed=0)
    infos["elevator_0"]["action_mask"]  # int8 per floor, 1 = the shield would let it through

The mask comes from a shield of its own that sees every snapshot of the episode (its commitments
and monitors are those of a shield in the loop); it advises, the env does not filter actions.
Kept here, not in sim/, because sim never imports the shield.
"""

from __future__ import annotations

import numpy as np

from ..sim.config import BuildingConfig
from ..sim.state import BuildingState
from .config import ShieldConfig
from .mask import safe_actions
from .shield import Shield


class ShieldMask:
    def __init__(self, config: BuildingConfig, shield_config: ShieldConfig | None = None):
        self.shield = Shield(config, shield_config)

    def reset(self) -> None:
        self.shield.reset()

    def __call__(self, state: BuildingState) -> np.ndarray:
        return safe_actions(state, self.shield)
