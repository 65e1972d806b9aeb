"""The core multi-car environment: numpy in, numpy out, no framework. The PettingZoo and
Gymnasium adapters (adapters.py) and the trainer all wrap this one class."""

from __future__ import annotations

import numpy as np

from .building import Building, StepResult
from .config import BuildingConfig
from .metrics import EpisodeMetrics, episode_metrics
from .observation import OBS_VERSION, Observer


class LiftEnv:
    """reset(seed) -> obs (n_cars, D); step(targets) -> obs, reward, terminated, truncated, info.

    Episodes end by time limit only (truncated=True after episode_steps); the building never
    reaches a terminal state. Out-of-range targets raise ValueError: repair is the shield's job.
    """

    def __init__(self, config: BuildingConfig | None = None, traffic: str = "morning_rush",
                 log: dict | None = None, obs_version: int = OBS_VERSION):
        self.config = config or BuildingConfig()
        self.building = Building(self.config, traffic, log)
        self.observer = Observer(self.config, obs_version)
        self.n_cars = self.config.n_elevators
        self.obs_dim = self.observer.dim
        self.state = self.building.state()

    def reset(self, seed: int = 0) -> np.ndarray:
        self.state = self.building.reset(seed)
        self.observer.reset()
        return self.observer.observe(self.state)

    def step(self, targets) -> tuple[np.ndarray, float, bool, bool, StepResult]:
        result = self.building.step(targets)
        self.state = self.building.state()
        obs = self.observer.observe(self.state)
        return obs, result.reward, False, self.building.done, result

    def metrics(self, **stats) -> EpisodeMetrics:
        return episode_metrics(self.building, **stats)
