"""PettingZoo ParallelEnv and Gymnasium Env adapters over LiftEnv (test-only peers: [dev] extra)."""

from __future__ import annotations

import functools

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from .config import BuildingConfig
from .env import LiftEnv
from .targets import check_target

OBS_LOW, OBS_HIGH = -1.0, 3.0  # bounds of every observation value (see observation.py)


class LiftParallelEnv(ParallelEnv):
    """Agents elevator_0.. each choose a target floor; all share the building's reward."""

    metadata = {"name": "liftshield_v1", "render_modes": []}

    def __init__(self, config: BuildingConfig | None = None, traffic: str = "morning_rush"):
        self.env = LiftEnv(config, traffic)
        self.possible_agents = [f"elevator_{i}" for i in range(self.env.n_cars)]
        self.agents: list[str] = []
        self.render_mode = None

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(OBS_LOW, OBS_HIGH, shape=(self.env.obs_dim,), dtype=np.float32)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(self.env.config.n_floors)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self.env.reset(0 if seed is None else seed)
        self.agents = list(self.possible_agents)
        return ({a: obs[i] for i, a in enumerate(self.agents)}, {a: {} for a in self.agents})

    def step(self, actions: dict):
        nf = self.env.config.n_floors
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}")
        targets = [check_target(actions[a], nf, a) for a in self.agents]
        obs, reward, terminated, truncated, _ = self.env.step(targets)
        agents = self.agents
        out = ({a: obs[i] for i, a in enumerate(agents)}, {a: float(reward) for a in agents},
               {a: terminated for a in agents}, {a: truncated for a in agents}, {a: {} for a in agents})
        if terminated or truncated:
            self.agents = []
        return out

    def close(self) -> None:
        pass


class LiftGymEnv(gymnasium.Env):
    """All cars as one agent: MultiDiscrete targets, the stacked observation as a Box."""

    metadata = {"render_modes": []}

    def __init__(self, config: BuildingConfig | None = None, traffic: str = "morning_rush"):
        self.env = LiftEnv(config, traffic)
        n, nf = self.env.n_cars, self.env.config.n_floors
        self.action_space = spaces.MultiDiscrete([nf] * n)
        self.observation_space = spaces.Box(OBS_LOW, OBS_HIGH, shape=(n, self.env.obs_dim),
                                            dtype=np.float32)
        self._seed = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._seed = seed
        else:
            self._seed += 1  # successive unseeded resets see fresh traffic, deterministically
        return self.env.reset(self._seed), {}

    def step(self, action):
        nf = self.env.config.n_floors
        try:  # an array's own elements (np.asarray would turn [True, 0] into integers)
            seq = list(action.ravel()) if isinstance(action, np.ndarray) else list(action)
        except TypeError:
            raise ValueError(f"action must be a sequence of {self.env.n_cars} floors, got {action!r}") from None
        targets = [check_target(a, nf, f"car {i}") for i, a in enumerate(seq)]
        if len(targets) != self.env.n_cars:
            raise ValueError(f"action must hold {self.env.n_cars} floors, got {len(targets)}")
        obs, reward, terminated, truncated, result = self.env.step(targets)
        return obs, float(reward), terminated, truncated, {"delivered": result.delivered}
