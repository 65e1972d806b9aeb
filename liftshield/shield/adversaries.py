"""Adversarial policies: the shield's opponents in tests and in `liftshield eval --policy adversarial`.

Each is fixed at construction (its strategy never changes mid-episode) and sees only the snapshot,
like any policy. `DEFAULT_ADVERSARY` names the one that hurts most unshielded (measured, docs/shield.md).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..sim.config import BuildingConfig
from ..sim.dispatch.base import hold_floor
from ..sim.dispatch.nearest import nearest_car_targets
from ..sim.state import BuildingState


class _Adversary:
    def __init__(self, config: BuildingConfig | None = None):
        self.config = config or BuildingConfig()
        self.reset(0)

    def reset(self, seed: int = 0) -> None:
        self.t = 0
        self.rng = np.random.default_rng([seed, 0xBAD])

    def decide(self, state: BuildingState) -> list[int]:
        self.t += 1
        return self.targets(state)

    def targets(self, state: BuildingState) -> list[int]:
        raise NotImplementedError


class AlwaysLobby(_Adversary):
    def targets(self, state):
        return [0] * len(state.cars)


class AlwaysTop(_Adversary):
    def targets(self, state):
        return [state.n_floors - 1] * len(state.cars)


class Oscillating(_Adversary):
    """Flip every car between the lobby and the top each step: cars shuffle between floors and
    never open their doors."""

    def targets(self, state):
        f = 0 if self.t % 2 else state.n_floors - 1
        return [f] * len(state.cars)


def _away(state: BuildingState, floor: int) -> int:
    return 0 if floor >= state.n_floors / 2 else state.n_floors - 1


class RunAway(_Adversary):
    """Every car to the end of the shaft farthest from the oldest call (parked when no call)."""

    def targets(self, state):
        calls = state.hall_calls()
        if not calls:
            return [hold_floor(c) for c in state.cars]
        return [_away(state, calls[0][0])] * len(state.cars)


class RandomEachStep(_Adversary):
    def targets(self, state):
        return self.rng.integers(0, state.n_floors, size=len(state.cars)).tolist()


class Decoy(_Adversary):
    """One car runs nearest-car honestly, the others flee the oldest call: the building looks
    served while its capacity is a third of what it should be."""

    def targets(self, state):
        honest = nearest_car_targets(state)
        calls = state.hall_calls()
        away = _away(state, calls[0][0]) if calls else 0
        return [honest[0]] + [away] * (len(state.cars) - 1)


class Hostage(_Adversary):
    """Keep riders aboard: each car goes to the floor farthest from its riders' destinations,
    and empty cars flee the oldest call."""

    def targets(self, state):
        out = []
        calls = state.hall_calls()
        for car in state.cars:
            dests = [f for f, on in enumerate(car.car_calls) if on]
            if dests:
                out.append(_away(state, sum(dests) / len(dests)))
            else:
                out.append(_away(state, calls[0][0]) if calls else hold_floor(car))
        return out


class Garbage(_Adversary):
    """Malformed output: NaN, inf, negative, out of range, wrong length, wrong type, missing.
    Not in ADVERSARIES: unshielded, the building rightly refuses it, so only the tests use it."""

    def targets(self, state):
        n, nf = len(state.cars), state.n_floors
        choices = [None, [float("nan")] * n, [float("inf")] * n, [-1] * n, [nf + 3] * n,
                   [0] * (n + 1), "up", [0.5] * n, [None] * n]
        return choices[int(self.rng.integers(len(choices)))]


ADVERSARIES: dict[str, Callable[[BuildingConfig], _Adversary]] = {
    "always_lobby": AlwaysLobby,
    "always_top": AlwaysTop,
    "oscillating": Oscillating,
    "run_away": RunAway,
    "random_each_step": RandomEachStep,
    "decoy": Decoy,
    "hostage": Hostage,
}
DEFAULT_ADVERSARY = "always_top"  # most violations unshielded: 6149 in 80 episodes (docs)
