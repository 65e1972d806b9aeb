"""The core multi-car environment: numpy in, numpy out, no framework. The PettingZoo and
Gymnasium adapters (adapters.py) and the trainer all wrap this one class."""

from __future__ import annotations

import numpy as np

from .building import Building, StepResult
from .config import BuildingConfig
from .context import ContextEstimator
from .metrics import EpisodeMetrics, episode_metrics
from .observation import encode, obs_dim


class LiftEnv:
    """reset(seed) -> obs (n_cars, D); step(targets) -> obs, reward, terminated, truncated, info.

    Episodes end by time limit only (truncated=True after episode_steps); the building never
    reaches a terminal state. Out-of-range targets raise ValueError: repair is the shield's job.
    """

    def __init__(self, config: BuildingConfig | None = None, traffic: str = "morning_rush",
                 log: dict | None = None):
        self.config = config or BuildingConfig()
        self.building = Building(self.config, traffic, log)
        self.context = ContextEstimator(self.config)
        self.n_cars = self.config.n_elevators
        self.obs_dim = obs_dim(self.config.n_floors, self.n_cars)
        self.state = self.building.state()

    def reset(self, seed: int = 0) -> np.ndarray:
        self.state = self.building.reset(seed)
        self.context.reset()
        return encode(self.state, self.context.update(self.state))

    def step(self, targets) -> tuple[np.ndarray, float, bool, bool, StepResult]:
        result = self.building.step(targets)
        self.state = self.building.state()
        obs = encode(self.state, self.context.update(self.state))
        return obs, result.reward, False, self.building.done, result

    def metrics(self, **stats) -> EpisodeMetrics:
        return episode_metrics(self.building, **stats)
