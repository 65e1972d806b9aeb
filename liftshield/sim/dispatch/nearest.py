"""Nearest-car: each hall call, oldest first, goes to the closest free car; riders are taken to
their nearest destination ahead. The shield's trusted fallback, so kept simple enough to trust."""

from __future__ import annotations

from collections.abc import Mapping

from ..state import BuildingState
from .base import NeedsConfig, hold_floor, next_car_call


def nearest_car_targets(state: BuildingState, reserved: Mapping[int, int] | None = None) -> list[int]:
    """`reserved` maps car -> floor for cars someone else (the shield's commitments) already drives:
    those cars are not free and their floors count as claimed."""
    reserved = reserved or {}
    targets: list[int | None] = []
    for i, car in enumerate(state.cars):
        targets.append(reserved[i] if i in reserved else next_car_call(car))
    free = {i for i, t in enumerate(targets) if t is None}
    claimed: set[int] = set(reserved.values())
    for floor, _direction, _wait in state.hall_calls():
        if floor in claimed:
            continue  # one car per floor: it opens for whichever way it serves first
        # A car already stopping at this floor on a rider's behalf serves it on the way.
        if any(t == floor for t in targets if t is not None):
            claimed.add(floor)
            continue
        if not free:
            break
        best = min(free, key=lambda i: (abs(state.cars[i].position - floor), i))
        targets[best] = floor
        free.discard(best)
        claimed.add(floor)
    return [hold_floor(state.cars[i]) if t is None else t for i, t in enumerate(targets)]


class NearestCarDispatcher(NeedsConfig):
    def decide(self, state: BuildingState) -> list[int]:
        return nearest_car_targets(state)
