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

import numpy as np

from .config import PATTERNS
from .state import DOWN, UP, BuildingState

OBS_VERSION = 1
WAIT_SCALE_S, WAIT_CLIP_S = 120.0, 240.0


def obs_dim(n_floors: int, n_elevators: int) -> int:
    return (4 + n_floors) + 2 * n_floors + 4 * (n_elevators - 1) + len(PATTERNS)


def encode(state: BuildingState, context: np.ndarray) -> np.ndarray:
    """Observation of every car, shape (n_elevators, obs_dim), float32."""
    nf, n = state.n_floors, len(state.cars)
    span = max(nf - 1, 1)
    cars = state.cars
    pos = np.array([c.position for c in cars], dtype=np.float32) / span
    dirs = np.array([c.direction for c in cars], dtype=np.float32)
    load = np.array([c.load for c in cars], dtype=np.float32) / state.capacity
    buttons = np.array([c.car_calls for c in cars], dtype=np.float32)

    wait = np.minimum(np.array(state.wait_up + state.wait_down, dtype=np.float32), WAIT_CLIP_S)
    lit = np.array(state.hall_up + state.hall_down, dtype=np.float32)
    hall = lit * (1.0 + wait / WAIT_SCALE_S)

    out = np.empty((n, obs_dim(nf, n)), dtype=np.float32)
    out[:, 0] = pos
    out[:, 1] = dirs == UP
    out[:, 2] = dirs == DOWN
    out[:, 3] = load
    out[:, 4:4 + nf] = buttons
    k = 4 + nf
    out[:, k:k + 2 * nf] = hall
    k += 2 * nf
    if n > 1:
        # others[i, j] = car (i + 1 + j) % n
        idx = (np.arange(n)[:, None] + np.arange(1, n)[None, :]) % n
        other = np.stack([pos[idx], dirs[idx], load[idx], pos[idx] - pos[:, None]], axis=2)
        out[:, k:k + 4 * (n - 1)] = other.reshape(n, -1)
        k += 4 * (n - 1)
    out[:, k:] = context
    return out
