"""Nearest-car: each hall call, oldest first, goes to the closest free car (more cars only while
the room sent there is less than the floor's waiting count); riders are taken to their nearest
destination ahead. The shield's trusted fallback, so kept simple enough to trust."""

from __future__ import annotations

from collections.abc import Mapping

from ..state import DOWN, UP, BuildingState
from .base import NeedsConfig, hold_floor, next_car_call


def nearest_car_targets(state: BuildingState, reserved: Mapping[int, int] | None = None) -> list[int]:
    """`reserved` maps car -> floor for cars someone else (the shield's commitments) already drives:
    those cars are not free and their floors count as covered by their room. A car not in normal
    service (its mode) is neither: the building drives it, so it holds where it is and covers nothing."""
    reserved = reserved or {}
    targets: list[int | None] = []
    out = None
    for i, car in enumerate(state.cars):
        if car.mode != "normal":
            out = out or set()
            out.add(i)
            targets.append(hold_floor(car))
        else:
            targets.append(reserved[i] if i in reserved else next_car_call(car))
    free = {i for i, t in enumerate(targets) if t is None}
    # Room already heading to each floor: a floor takes another car only while the cars sent
    # there cannot hold everyone waiting (a lobby queue at morning rush needs more than one).
    room = [0] * state.n_floors
    for i, t in enumerate(targets):
        if t is not None and not (out and i in out):
            room[t] += state.capacity - state.cars[i].load
    for floor, _direction, _wait in state.hall_calls():
        while free and room[floor] < state.waiting[floor]:
            best = min(free, key=lambda i: (abs(state.cars[i].position - floor), i))
            targets[best] = floor
            free.discard(best)
            room[floor] += state.capacity - state.cars[best].load
        if not free:
            break
    _sweep_through(state, targets, {**reserved, **dict.fromkeys(out, -1)} if out else reserved)
    return [hold_floor(state.cars[i]) if t is None else t for i, t in enumerate(targets)]


def _sweep_through(state: BuildingState, targets: list[int | None], reserved: Mapping[int, int]) -> None:
    """A free car climbing to a down call first goes on to the highest down call above it that no
    car is sent to, and sweeps down through both (mirror for up calls below): otherwise the
    calls farther out lose their car to each nearer call in turn and starve (evening rush)."""
    sent = {t for t in targets if t is not None}
    for i, t in enumerate(targets):
        car = state.cars[i]
        if t is None or i in reserved or car.load:
            continue
        p = car.position
        if (p < t or car.direction == UP) and state.hall_down[t] and not state.hall_up[t]:
            beyond = [g for g in range(state.n_floors) if g > max(t, p) and state.hall_down[g]
                      and g not in sent]
            if beyond:
                targets[i] = max(beyond)
                sent.add(targets[i])
        elif (p > t or car.direction == DOWN) and state.hall_up[t] and not state.hall_down[t]:
            beyond = [g for g in range(state.n_floors) if g < min(t, p) and state.hall_up[g]
                      and g not in sent]
            if beyond:
                targets[i] = min(beyond)
                sent.add(targets[i])


class NearestCarDispatcher(NeedsConfig):
    def decide(self, state: BuildingState) -> list[int]:
        return nearest_car_targets(state)
