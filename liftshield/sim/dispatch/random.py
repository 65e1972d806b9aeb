"""Random dispatch: a uniform floor per car each step. The floor of every comparison."""

from __future__ import annotations

import numpy as np

from ..config import BuildingConfig
from ..state import BuildingState


class RandomDispatcher:
    def __init__(self, config: BuildingConfig | None = None, seed: int = 0):
        self.config = config or BuildingConfig()
        self.reset(seed)

    def reset(self, seed: int = 0) -> None:
        # Offset keeps the dispatcher's stream apart from the traffic stream of the same seed.
        self._rng = np.random.default_rng([seed, 0xD15])

    def decide(self, state: BuildingState) -> list[int]:
        return self._rng.integers(0, state.n_floors, size=len(state.cars)).tolist()
