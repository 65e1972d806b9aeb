"""Observation layouts (contract): the one encoder for training, evaluation and the controller.

Layout v1, per car, for F floors and N cars, D = (4 + F) + 2F + 4(N - 1) + 4 values (46 on the
default building):

  own state   4 + F : position / (F-1), moving up, moving down, load / capacity, car button per floor
  hall calls     2F : per floor the up call, then per floor the down call: 0 if unlit, else
                      1 + min(wait, 240 s) / 120 s (so a fresh call reads 1, a 2-minute call 2)
  other cars 4(N-1) : for the other cars in order i+1, i+2, ... (cyclic): position / (F-1),
                      direction (-1, 0, +1), load / capacity, (their position - own) / (F-1)
  context         4 : one-hot over PATTERNS from ContextEstimator (never the true pattern)

Layout v2 appends F values: a one-hot of the target ETD would give this car now (the advice of
the strongest heuristic, computed from the same snapshot), so the network starts from ETD's
decision and learns where to depart from it. v2 is D + F values (56 on the default building).

`Observer` holds what an observation needs beyond one snapshot (the context estimator, and ETD's
assignment memory for v2); every consumer builds its observations through one.
"""

from __future__ import annotations

import numpy as np

from .config import PATTERNS, BuildingConfig
from .context import ContextEstimator
from .dispatch.etd import ETDDispatcher
from .state import DOWN, UP, BuildingState

OBS_VERSIONS = (1, 2)
OBS_VERSION = 1  # the chapter's layout; the default when none is named
WAIT_SCALE_S, WAIT_CLIP_S = 120.0, 240.0


def obs_dim(n_floors: int, n_elevators: int, version: int = OBS_VERSION) -> int:
    v1 = (4 + n_floors) + 2 * n_floors + 4 * (n_elevators - 1) + len(PATTERNS)
    return v1 + (n_floors if version == 2 else 0)


def check_version(version) -> int:
    if version not in OBS_VERSIONS:
        raise ValueError(f"observation layout v{version} is unknown (known: "
                         f"{', '.join(f'v{v}' for v in OBS_VERSIONS)})")
    return version


class Observer:
    """`observe(state)` -> observations (n_elevators, obs_dim) for one building's snapshot stream.

    Resets itself when the stream starts over (a snapshot not later than the last one)."""

    def __init__(self, config: BuildingConfig, version: int = OBS_VERSION):
        self.config, self.version = config, check_version(version)
        # v2's advising ETD keeps its own context estimate of this same stream: use that one.
        self.advisor = ETDDispatcher(config) if version == 2 else None
        self._context = None if self.advisor else ContextEstimator(config)
        self.dim = obs_dim(config.n_floors, config.n_elevators, version)
        self._last_step = -1

    @property
    def context(self) -> ContextEstimator:
        return self.advisor.context if self.advisor else self._context

    def reset(self) -> None:
        if self.advisor is not None:
            self.advisor.reset()
        else:
            self._context.reset()
        self._last_step = -1

    def observe(self, state: BuildingState) -> np.ndarray:
        if state.step <= self._last_step:
            self.reset()
        self._last_step = state.step
        if self.advisor is None:
            return encode(state, self.context.update(state))
        targets = self.advisor.decide(state)  # updates the advisor's context first
        advice = np.zeros((len(state.cars), state.n_floors), np.float32)
        advice[np.arange(len(state.cars)), targets] = 1.0
        return np.concatenate([encode(state, self.context.onehot()), advice], axis=1)


def encode(state: BuildingState, context: np.ndarray) -> np.ndarray:
    """Observation of every car, shape (n_elevators, obs_dim), float32.

    Built as plain lists and converted once: at this size that is faster than numpy slicing.
    """
    nf, n = state.n_floors, len(state.cars)
    span, cap = float(max(nf - 1, 1)), state.capacity
    hall = [1.0 + min(w, WAIT_CLIP_S) / WAIT_SCALE_S if lit else 0.0
            for lit, w in zip(state.hall_up + state.hall_down, state.wait_up + state.wait_down)]
    # A car not in normal service reads as full in the other cars' rows: nobody can count on it
    # for a pickup (the layout keeps its shape, so shipped models still fit; docs/model.md).
    feats = [(c.position / span, float(c.direction), c.load / cap if c.mode == "normal" else 1.0)
             for c in state.cars]
    ctx = [float(v) for v in context]
    rows = []
    for i, car in enumerate(state.cars):
        pos, direction, _ = feats[i]
        load = car.load / cap
        row = [pos, float(direction == UP), float(direction == DOWN), load, *car.car_calls, *hall]
        for j in range(1, n):  # the other cars in cyclic order i+1, i+2, ...
            q = feats[(i + j) % n]
            row += (q[0], q[1], q[2], q[0] - pos)
        row += ctx
        rows.append(row)
    return np.array(rows, dtype=np.float32)
