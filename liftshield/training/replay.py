"""Shared replay of joint transitions (all cars at once), as numpy arrays, plus n-step folding.

A transition is (obs (n_cars, D), actions (n_cars,), reward, next_obs, discount) where discount
is gamma**k for a k-step return (episodes end by time limit only, so every transition
bootstraps). The first `reserved` slots hold demonstrations and are never overwritten. `expert`
holds the expert's (ETD's) action per car where one is known (-1 elsewhere): the demonstrations'
own actions, and with DAgger the expert's label of a state the learner visited.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class Replay:
    def __init__(self, capacity: int, n_cars: int, obs_dim: int, n_actions: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, n_cars, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, n_cars, obs_dim), np.float32)
        self.actions = np.zeros((capacity, n_cars), np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.discounts = np.zeros(capacity, np.float32)
        self.next_mask = np.ones((capacity, n_cars, n_actions), np.bool_)  # safe actions at next_obs
        self.expert = np.full((capacity, n_cars), -1, np.int64)
        self.size = 0
        self.reserved = 0
        self._next = 0

    def add(self, obs, actions, reward, next_obs, discount, next_mask=None, expert=None) -> None:
        i = self._next
        self.obs[i], self.actions[i], self.rewards[i] = obs, actions, reward
        self.next_obs[i], self.discounts[i] = next_obs, discount
        self.next_mask[i] = True if next_mask is None else next_mask
        self.expert[i] = -1 if expert is None else expert
        self.size = max(self.size, i + 1)
        self._next = i + 1 if i + 1 < self.capacity else self.reserved

    def reserve(self) -> None:
        """Freeze everything stored so far (the demonstrations): later adds wrap past it."""
        if self.size >= self.capacity:
            raise ValueError("demonstrations fill the whole replay buffer")
        self.reserved = self.size
        self._next = self.size

    def sample(self, rng: np.random.Generator, batch: int, demo_fraction: float = 0.0):
        """Indices of a batch: demo_fraction of it from the demonstrations (if any), the rest
        uniformly from everything stored. Returns (idx, is_demo)."""
        n_demo = int(round(batch * demo_fraction)) if self.reserved else 0
        if self.size == self.reserved:  # only demonstrations so far
            n_demo = batch
        idx_demo = rng.integers(0, self.reserved, n_demo) if n_demo else np.empty(0, np.int64)
        idx_rest = rng.integers(0, self.size, batch - n_demo)
        idx = np.concatenate([idx_demo, idx_rest])
        return idx, idx < self.reserved

    def state_dict(self) -> dict:
        n = self.size
        return {"obs": self.obs[:n], "next_obs": self.next_obs[:n], "actions": self.actions[:n],
                "rewards": self.rewards[:n], "discounts": self.discounts[:n],
                "next_mask": self.next_mask[:n], "expert": self.expert[:n],
                "meta": np.array([self.size, self.reserved, self._next], np.int64)}

    def load_state_dict(self, d: dict) -> None:
        n = int(d["meta"][0])
        for key in ("obs", "next_obs", "actions", "rewards", "discounts", "next_mask", "expert"):
            if key in d:
                getattr(self, key)[:n] = d[key]
        self.size, self.reserved, self._next = (int(v) for v in d["meta"])


class NStep:
    """Folds one-step transitions into n-step ones: emits (obs_t, a_t, sum_k g^k r_t+k,
    obs_t+n, g^n). `flush` at the end of an episode emits the shorter tails (bootstrapping from
    the last observation, since the episode was cut by time, not ended)."""

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma = n, gamma
        self.buf: deque = deque()

    def push(self, obs, actions, reward, next_obs, next_mask=None, expert=None) -> list[tuple]:
        self.buf.append((obs, actions, reward, expert))
        if len(self.buf) < self.n:
            return []
        out = [self._fold(next_obs, next_mask)]
        self.buf.popleft()
        return out

    def flush(self, next_obs, next_mask=None) -> list[tuple]:
        out = []
        while self.buf:
            out.append(self._fold(next_obs, next_mask))
            self.buf.popleft()
        return out

    def _fold(self, next_obs, next_mask):
        ret, g = 0.0, 1.0
        for _o, _a, r, _e in self.buf:
            ret += g * r
            g *= self.gamma
        obs, actions, _, expert = self.buf[0]
        return obs, actions, ret, next_obs, g, next_mask, expert
