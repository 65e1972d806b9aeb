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
    """Agents elevator_0.. each choose a target floor; all share the building's reward.

    With `action_mask` (an object with reset() and a call state -> bool (n_cars, n_floors), e.g.
    shield/env_mask.py's ShieldMask) every agent's info holds "action_mask", int8 per floor, as
    in PettingZoo's action-masking tutorial."""

    metadata = {"name": "liftshield_v1", "render_modes": []}

    def __init__(self, config: BuildingConfig | None = None, traffic: str = "morning_rush",
                 action_mask=None):
        self.env = LiftEnv(config, traffic)
        self.possible_agents = [f"elevator_{i}" for i in range(self.env.n_cars)]
        self.agents: list[str] = []
        self.render_mode = None
        self.action_mask = action_mask
        self._started = False

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(OBS_LOW, OBS_HIGH, shape=(self.env.obs_dim,), dtype=np.float32)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(self.env.config.n_floors)

    def _infos(self, agents: list[str]) -> dict:
        if self.action_mask is None:
            return {a: {} for a in agents}
        mask = self.action_mask(self.env.state).astype(np.int8)
        return {a: {"action_mask": mask[i]} for i, a in enumerate(agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self.env.reset(0 if seed is None else seed)
        if self.action_mask is not None:
            self.action_mask.reset()
        self.agents = list(self.possible_agents)
        self._started = True
        return {a: obs[i] for i, a in enumerate(self.agents)}, self._infos(self.agents)

    def step(self, actions: dict):
        if not self.agents:
            raise ValueError("the episode is over: call reset() before stepping again"
                             if self._started else "call reset() before the first step")
        unknown = [str(a) for a in actions if a not in self.agents]
        if unknown:
            raise ValueError(f"unknown agent {', '.join(unknown)} (agents: {', '.join(self.agents)})")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}")
        nf = self.env.config.n_floors
        targets = [check_target(actions[a], nf, a) for a in self.agents]
        obs, reward, terminated, truncated, _ = self.env.step(targets)
        agents = self.agents
        done = terminated or truncated
        infos = {a: {} for a in agents} if done else self._infos(agents)
        out = ({a: obs[i] for i, a in enumerate(agents)}, {a: float(reward) for a in agents},
               {a: terminated for a in agents}, {a: truncated for a in agents}, infos)
        if done:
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
        self._ended: bool | None = None  # None until the first reset

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._seed = seed
        else:
            self._seed += 1  # successive unseeded resets see fresh traffic, deterministically
        self._ended = False
        return self.env.reset(self._seed), {}

    def step(self, action):
        if self._ended is None:
            raise ValueError("call reset() before the first step")
        if self._ended:
            raise ValueError("the episode is over (truncated): call reset() before stepping again")
        nf = self.env.config.n_floors
        try:  # an array's own elements (np.asarray would turn [True, 0] into integers)
            seq = list(action.ravel()) if isinstance(action, np.ndarray) else list(action)
        except TypeError:
            raise ValueError(f"action must be a sequence of {self.env.n_cars} floors, got {action!r}") from None
        targets = [check_target(a, nf, f"car {i}") for i, a in enumerate(seq)]
        if len(targets) != self.env.n_cars:
            raise ValueError(f"action must hold {self.env.n_cars} floors, got {len(targets)}")
        obs, reward, terminated, truncated, result = self.env.step(targets)
        self._ended = terminated or truncated
        return obs, float(reward), terminated, truncated, {"delivered": result.delivered}
