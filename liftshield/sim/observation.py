"""Observation layout v1 (contract): the one encoder for training, evaluation and the controller.

Per car, for F floors and N cars, D = (4 + F) + 2F + 4(N - 1) + 4 values (46 on the default building):

  own state   4 + F : position / (F-1), moving up, moving down, load / capacity, car button per floor
  hall calls     2F : per floor the up call, then per floor the down call: 0 if unlit, else
                      1 + min(wait, 240 s) / 120 s (so a fresh call reads 1, a 2-minute call 2)
  other cars 4(N-1) : for the other cars in order i+1, i+2, ... (cyclic): position / (F-1),
                      direction (-1, 0, +1), load / capacity, (their position - own) / (F-1)
  context         4 : one-hot over PATTERNS from ContextEstimator (never the true pattern)
"""

from __future__ import annotations

import functools

import numpy as np

from .config import PATTERNS
from .state import DOWN, UP, BuildingState

OBS_VERSION = 1
WAIT_SCALE_S, WAIT_CLIP_S = 120.0, 240.0


def obs_dim(n_floors: int, n_elevators: int) -> int:
    return (4 + n_floors) + 2 * n_floors + 4 * (n_elevators - 1) + len(PATTERNS)


@functools.lru_cache(maxsize=64)
def _others_index(n: int) -> np.ndarray:
    """others[i, j] = car (i + 1 + j) % n: each car sees the rest in a fixed cyclic order."""
    return (np.arange(n)[:, None] + np.arange(1, n)[None, :]) % n


def encode(state: BuildingState, context: np.ndarray) -> np.ndarray:
    """Observation of every car, shape (n_elevators, obs_dim), float32."""
    nf, n = state.n_floors, len(state.cars)
    span = float(max(nf - 1, 1))
    cars = state.cars
    feat = np.array([(c.position / span, c.direction, c.load / state.capacity, c.position / span)
                     for c in cars], dtype=np.float32)  # the 4 features others see, see below
    hall = [1.0 + min(w, WAIT_CLIP_S) / WAIT_SCALE_S if lit else 0.0
            for lit, w in zip(state.hall_up + state.hall_down, state.wait_up + state.wait_down)]

    out = np.empty((n, obs_dim(nf, n)), dtype=np.float32)
    out[:, 0] = feat[:, 0]
    out[:, 1] = feat[:, 1] == UP
    out[:, 2] = feat[:, 1] == DOWN
    out[:, 3] = feat[:, 2]
    out[:, 4:4 + nf] = [c.car_calls for c in cars]
    k = 4 + nf
    out[:, k:k + 2 * nf] = hall
    k += 2 * nf
    if n > 1:
        other = feat[_others_index(n)]  # (n, n-1, 4)
        other[:, :, 3] -= feat[:, 3, None]  # relative position
        out[:, k:k + 4 * (n - 1)] = other.reshape(n, -1)
        k += 4 * (n - 1)
    out[:, k:] = context
    return out
