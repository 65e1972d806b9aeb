"""SCAN / collective control, car by car: keep the direction of travel while any rider's
destination or any hall call lies ahead, heading for the farthest of them (the car stops on the
way for riders and same-direction calls); reverse only when nothing is left ahead."""

from __future__ import annotations

from ..state import IDLE, BuildingState, CarState
from .base import NeedsConfig, car_call_floors, hold_floor


def _demand(state: BuildingState, car: CarState) -> list[int]:
    floors = car_call_floors(car)
    floors += [f for f in range(state.n_floors) if state.hall_up[f] or state.hall_down[f]]
    return floors


def collective_target(state: BuildingState, car: CarState) -> int:
    if car.mode != "normal":  # the building drives it (its command is overridden)
        return hold_floor(car)
    p = car.position
    demand = _demand(state, car)
    if not demand:
        return hold_floor(car)
    if car.direction != IDLE:
        d = car.direction
        ahead = [f for f in demand if (f - p) * d > 0 or (f == p and car.load == 0)]
        if ahead:
            return max(ahead, key=lambda f: (f - p) * d)
        behind = [f for f in demand if (f - p) * d <= 0]
        return max(behind, key=lambda f: (p - f) * d)
    # Idle: head for the nearest demand (lower floor on ties, deterministic).
    return min(demand, key=lambda f: (abs(f - p), f))


def collective_targets(state: BuildingState) -> list[int]:
    return [collective_target(state, car) for car in state.cars]


class CollectiveDispatcher(NeedsConfig):
    def decide(self, state: BuildingState) -> list[int]:
        return collective_targets(state)
