"""The dispatcher contract and small helpers shared by the heuristics."""

from __future__ import annotations

from typing import Protocol

from ..config import BuildingConfig
from ..state import DOWN, IDLE, UP, BuildingState, CarState


class Dispatcher(Protocol):
    """`decide` sees only the snapshot; `reset` clears any memory for a new episode."""

    def decide(self, state: BuildingState) -> list[int]: ...

    def reset(self, seed: int = 0) -> None: ...


def hold_floor(car: CarState) -> int:
    """The floor a car should settle at when it has nothing to do: where it is, or the next floor
    in its direction of travel when it is between floors (no reversal mid-shaft)."""
    if car.at_floor:
        return int(car.position)
    base = int(car.position)
    return base + 1 if car.direction == UP else base


def car_call_floors(car: CarState) -> list[int]:
    return [f for f, on in enumerate(car.car_calls) if on]


def next_car_call(car: CarState) -> int | None:
    """The nearest rider destination ahead in the car's direction, else the nearest at all."""
    calls = car_call_floors(car)
    if not calls:
        return None
    p = car.position
    if car.direction != IDLE:
        ahead = [f for f in calls if (f - p) * car.direction > 0]
        if ahead:
            return min(ahead, key=lambda f: abs(f - p))
    return min(calls, key=lambda f: (abs(f - p), f))


class NeedsConfig:
    """Mixin: heuristics built from the building config (all take it, most ignore most of it)."""

    def __init__(self, config: BuildingConfig | None = None):
        self.config = config or BuildingConfig()

    def reset(self, seed: int = 0) -> None:
        pass


__all__ = ["Dispatcher", "hold_floor", "car_call_floors", "next_car_call", "NeedsConfig",
           "UP", "DOWN", "IDLE"]
