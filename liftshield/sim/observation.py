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
    """Observation of every car, shape (n_elevators, obs_dim), float32.

    Built as plain lists and converted once: at this size that is faster than numpy slicing.
    """
    nf, n = state.n_floors, len(state.cars)
    span, cap = float(max(nf - 1, 1)), state.capacity
    hall = [1.0 + min(w, WAIT_CLIP_S) / WAIT_SCALE_S if lit else 0.0
            for lit, w in zip(state.hall_up + state.hall_down, state.wait_up + state.wait_down)]
    feats = [(c.position / span, float(c.direction), c.load / cap) for c in state.cars]
    ctx = [float(v) for v in context]
    rows = []
    for i, car in enumerate(state.cars):
        pos, direction, load = feats[i]
        row = [pos, float(direction == UP), float(direction == DOWN), load, *car.car_calls, *hall]
        for j in range(1, n):  # the other cars in cyclic order i+1, i+2, ...
            q = feats[(i + j) % n]
            row += (q[0], q[1], q[2], q[0] - pos)
        row += ctx
        rows.append(row)
    return np.array(rows, dtype=np.float32)
