"""Rules 4 (max_wait) and 5 (service_interval): commit a car to a hall call (or a floor) early enough to keep the promise.

A commitment names one car and holds until served: a call commitment until the passenger who was
oldest when it was made has boarded (the call goes dark or its oldest wait restarts), a floor
commitment until a car stands at the floor with doors open and room. It moves to another car only
when the held car could no longer make it in time and another is clearly sooner (no thrash), or,
at 10 x 3, in an exchange: a call past its guard that the car left would board late takes the
car holding this one, which moves to the car left where it stays in time (`Shield._exchange`).
"""

from __future__ import annotations

import math

from dataclasses import dataclass

from ..sim.config import BuildingConfig
from ..sim.dispatch.base import car_call_floors, next_car_call
from ..sim.state import IDLE, UP, BuildingState, CarState
from .forward import queue_share

REASSIGN_GAIN_STEPS = 10  # a commitment changes car only if the new one is this much sooner


@dataclass(slots=True)
class Commitment:
    floor: int
    direction: int  # UP/DOWN for a call commitment, IDLE for a floor (service) commitment
    car: int
    arrival_step: int  # the oldest passenger's arrival when committed (calls only)
    since_s: float
    reason: str
    # Made before its guard, whatever the policy proposed (a floor's last able car): the shield's
    # own plan, so its repairs are no sign against the policy (the intervention-rate red flag).
    early: bool = False


def _between(g: float, a: float, b: float) -> bool:
    lo, hi = (a, b) if a <= b else (b, a)
    return lo <= g <= hi


def can_board(car: CarState, floor: int, direction: int, capacity: int) -> bool:
    """Whether the car, driven straight to `floor`, arrives able to board `direction` passengers
    (IDLE: any): every rider not dropped on the way is bound beyond the floor in that direction,
    and there is room (each car call dropped on the way frees at least one place)."""
    calls = car_call_floors(car)
    if room_at(car, floor, capacity) <= 0:
        return False
    return direction == IDLE or all(_between(g, car.position, floor) or (g - floor) * direction > 0
                                    for g in calls)


def room_at(car: CarState, floor: int, capacity: int) -> int:
    """Places the car has on reaching `floor` straight (at least: each car call dropped on the way,
    the floor's own included, frees one)."""
    dropped = sum(1 for g in car_call_floors(car) if _between(g, car.position, floor))
    return capacity - (car.load - dropped)


def eta_steps(state: BuildingState, config: BuildingConfig, i: int, floor: int, direction: int,
              express: bool = False) -> float:
    """Estimated steps until car i can board at `floor` going `direction` (IDLE: just stop there
    with room): travel, a dwell per stop on the way, the car's own dwell; a car that must first
    deliver riders the other way sweeps them out before heading over. A route on which the car
    would be captured first (docs/shield.md) costs a round trip of the shaft extra, unless the
    car runs `express` (hall-call bypass: it boards nobody before the floor, so nothing captures it)."""
    car = state.cars[i]
    tpf, dw = config.ticks_per_floor, config.dwell_steps
    capture = 0 if express else 2 * (state.n_floors - 1) * tpf
    t = float(dw if car.doors_open else 0)
    calls = car_call_floors(car)
    if can_board(car, floor, direction, state.capacity):
        between = sum(1 for g in calls if _between(g, car.position, floor) and g != floor)
        t += abs(floor - car.position) * tpf + between * dw
        m = 1 if floor > car.position else -1 if floor < car.position else car.direction
        if direction != IDLE and m == -direction and _captured(state, car.position, floor, m):
            t += capture
        return t
    return t + _delivered_eta(state, config, car, floor, direction, capture)


def delivered_eta(state: BuildingState, config: BuildingConfig, i: int, floor: int, direction: int) -> float:
    """Steps until car i, run express, has delivered every rider (sweeping their floors from its
    side) and then boards at `floor` going `direction`: the drive that carries nobody away."""
    car = state.cars[i]
    return (config.dwell_steps if car.doors_open else 0) + _delivered_eta(state, config, car, floor, direction, 0)


def detour_steps(state: BuildingState, config: BuildingConfig, i: int, floor: int) -> float:
    """Rider-steps a straight drive of car i to `floor` adds to its riders' trips: each rider whose
    floor lies behind the car rides out to `floor` and back (the snapshot has floors, not riders:
    the load shared evenly over the floors)."""
    car = state.cars[i]
    p, calls = car.position, car_call_floors(car)
    behind = sum(1 for g in calls if (g - p) * (floor - p) < 0)
    return car.load * behind / len(calls) * 2 * abs(floor - p) * config.ticks_per_floor if behind else 0.0


def _delivered_eta(state: BuildingState, config: BuildingConfig, car: CarState, floor: int,
                   direction: int, capture: float) -> float:
    # Deliver first: sweep the riders' floors from the car's side, then go to the call.
    tpf, dw = config.ticks_per_floor, config.dwell_steps
    t = 0.0
    p, route = car.position, _sweep(car, car_call_floors(car))
    for g in route:
        t += abs(g - p) * tpf + dw
        p = g
    t += abs(floor - p) * tpf
    if direction != IDLE:
        way = 1 if floor > p else -1 if floor < p else direction
        lit = state.hall_up if way > 0 else state.hall_down
        # Emptied at p and heading the call's way, it first boards p's queue: a long one fills it.
        if way == direction and lit[int(p)] and state.waiting[int(p)] >= state.capacity:
            t += capture
        elif way == -direction and _captured(state, p, floor, way):
            t += capture
    return t


def _captured(state: BuildingState, start: float, floor: int, way: int) -> bool:
    """Travelling `way` from start to floor against the call's direction, the car stops for any
    hall call of its own travel direction on the way (or at the floor itself), and riders bound
    that way keep it from boarding the call."""
    lit = state.hall_up if way > 0 else state.hall_down
    lo, hi = (start, floor) if start <= floor else (floor, start)
    return any(lit[g] for g in range(state.n_floors) if lo < g <= hi or (g == floor))


def _sweep(car: CarState, calls: list[int]) -> list[int]:
    p = car.position
    d = car.direction if car.direction != IDLE else (1 if min(calls, key=lambda g: abs(g - p)) >= p else -1)
    ahead = sorted((g for g in calls if (g - p) * d >= 0), key=lambda g: (g - p) * d)
    behind = sorted((g for g in calls if (g - p) * d < 0), key=lambda g: (p - g) * d)
    return ahead + behind


def route_eta(state: BuildingState, config: BuildingConfig, i: int, target: int, floor: int,
              direction: int, worst: bool = False) -> float | None:
    """Steps until car i, driven to `target` as it is now, boards at `floor` going `direction` on
    the way (passing it in that direction, or turning at `target` beyond it and coming back);
    None when that route does not serve the call. How the shield leaves a policy's sweep alone.
    `worst`: a turning route turns at the end of the shaft, as it does when anyone boarding on
    the way out rides there."""
    car = state.cars[i]
    tpf, dw = config.ticks_per_floor, config.dwell_steps
    p = car.position
    if target == floor or direction == IDLE:
        if target != floor or not can_board(car, floor, direction, state.capacity):
            return None
        return eta_steps(state, config, i, floor, direction)
    m = 1 if target > p else -1 if target < p else IDLE
    calls = car_call_floors(car)
    if m == direction and _between(floor, p, target) and can_board(car, floor, direction, state.capacity):
        stops = sum(1 for g in calls if _between(g, p, floor) and g != floor)
        return abs(floor - p) * tpf + stops * dw
    if m == -direction and (target - floor) * m > 0 and (floor - p) * m >= 0:
        # Up past the floor to turn at target, then back down through it (or the mirror):
        # every rider must be off by the turn and the car must have room then.
        if not all(_between(g, p, target) for g in calls) or car.load >= state.capacity + len(calls):
            return None
        stops = len(calls)
        if worst:
            target = state.n_floors - 1 if m > 0 else 0
        return (abs(target - p) + abs(target - floor)) * tpf + stops * dw
    return None


def route_holds(state: BuildingState, i: int, target: int, floor: int) -> bool:
    """Whether car i, driven to `target` as it is now, still reaches `floor` with room whatever it
    boards on the way: the queues at the lit calls of its travel direction before the floor (or
    before `target`, on a route that turns there beyond the floor), added to the riders it
    keeps, do not fill it. (Refusing every turning route with a call on the way out as well
    cost ETD 4% of its evening wait at 20 x 5 and changed no kept case.)"""
    car = state.cars[i]
    p = car.position
    m = 1 if target > p else -1 if target < p else 0
    if m == 0:
        return True
    lit = state.hall_up if m > 0 else state.hall_down
    end = target if (target - floor) * m > 0 else floor
    on_way = [g for g in range(state.n_floors) if lit[g] and (g - p) * m > 0 and (end - g) * m > 0]
    dropped = sum(1 for g in car_call_floors(car) if (g - p) * m > 0 and (floor - g) * m >= 0)
    return car.load - dropped + sum(state.waiting[g] for g in on_way) < state.capacity


def room_along(state: BuildingState, car: CarState, floors: list[int], way: int,
               arriving: int | None = None) -> bool:
    """A car sweeping `way` through its stops at `floors` (those behind it do not count) has
    room at each, whoever waits at the earlier ones boarding and only its riders for floors up
    to there getting off; at floor `arriving`, one more than waits now (its queue grows while
    the doors stand open)."""
    p = car.position
    calls = car_call_floors(car)
    ahead = sorted({g for g in floors if (g - p) * way > 0}, key=lambda g: (g - p) * way)
    boarded = 0
    for g in ahead:
        dropped = sum(1 for h in calls if (h - p) * way > 0 and (g - h) * way >= 0)
        if car.load - dropped + boarded >= state.capacity:
            return False
        boarded += state.waiting[g] + (1 if g == arriving else 0)
    return True


def room_on_sweep(state: BuildingState, car: CarState, floors: list[int], direction: int,
                  coming: list[float]) -> bool:
    """A car run through `floors` in the given order (the first may lie behind it), boarding
    `direction`, has room at each for its whole queue of that way, the `coming` more expected
    there by then and one more, after boarding everyone at the earlier ones (each of its riders'
    floors passed on the way frees a place). Stricter than `room_along`, which asks a place for
    one at each stop: a stack's car must take a stop's queue whole, else its remainder waits for
    another car. A floor with both ways lit is split as the backup window splits it
    (`queue_share`; seen: floor 7's five counted whole, with its up call held by another car,
    left a down call at 19 uncommitted for 56 s while a car with room passed under it: 144 s)."""
    calls = car_call_floors(car)
    p, load = car.position, car.load
    dropped: set[int] = set()
    lit = state.hall_up if direction == UP else state.hall_down
    for g, extra in zip(floors, coming):
        dropped |= {h for h in calls if min(p, g) <= h <= max(p, g)}
        queue = (queue_share(state, g, direction) if lit[g] else 0) + math.ceil(extra) + 1
        if load - len(dropped) + queue > state.capacity:
            return False
        load += queue
        p = g
    return True


def drive_target(state: BuildingState, c: Commitment) -> int:
    """Where the committed car is sent this step: the floor, or, while riders bound the other way
    are aboard, their next floor (delivered first, never held hostage)."""
    car = state.cars[c.car]
    if can_board(car, c.floor, c.direction, state.capacity):
        return c.floor
    nxt = next_car_call(car)
    return c.floor if nxt is None else nxt


def needs_express(state: BuildingState, config: BuildingConfig, c: Commitment, target: int,
                  slack_s: float, strict: bool = True, whole_queue: bool = False) -> bool:
    """Whether the committed car, driven to `target` this step, must run express (hall-call bypass)
    to keep its commitment: always when it goes elsewhere first (its riders); against the call's
    direction (riders boarded on the way would bar the call's direction: capture) once a capture's
    detour could use up the slack; on a run in the call's direction, only once stopping at every call on the way could use up the
    `slack_s` left, or the queues on the way could fill it. Stopping while there is slack keeps the
    car serving: at a tall building's rush an express car that passes calls with room costs the
    throughput the promise needs."""
    car = state.cars[c.car]
    if target != c.floor or c.direction == IDLE:
        return True
    p = car.position
    m = 1 if c.floor > p else -1 if c.floor < p else 0
    if m == 0:
        return False
    tpf, dw = config.ticks_per_floor, config.dwell_steps
    if m != c.direction:
        # Against the call's way: riders boarded on the way (or at the floor, the car arriving
        # that way) would ride on past the floor first: a capture. Always express where `strict`
        # (a call lit ahead during the step would stop a plain car before the next decision);
        # elsewhere plain stops while even that detour (on to the end of the shaft, back to the
        # floor, a stop at every floor) fits in the slack.
        if strict:
            return True
        end = state.n_floors - 1 if m > 0 else 0
        floors = abs(end - p) + abs(end - c.floor)
        return (floors * tpf + (floors + 1) * dw + 1) * state.step_s > slack_s
    lit = state.hall_up if m > 0 else state.hall_down
    on_way = [g for g in range(state.n_floors) if lit[g] and (g - p) * m > 0 and (c.floor - g) * m > 0]
    # A car standing at a floor boards its queue of the way it leaves (`strict`: seen, a car sent
    # up from the lobby to a call at floor 2 filled with the lobby's queue and passed the call).
    here = [int(p)] if strict and car.at_floor and lit[int(p)] else []
    # ... and that queue grows while the doors stay open: the step's arrivals come before the car
    # moves (seen: a car committed to floor 1's up call, empty at the lobby, sent up plain past
    # the lobby's queue of 7 with 8 places; one more came, it left full, and floor 1 went 94 s
    # without a stop).
    arriving = 1 if here else 0
    dropped = sum(1 for g in car_call_floors(car) if (g - p) * m > 0 and (c.floor - g) * m > 0)
    if car.load - dropped + sum(state.waiting[g] for g in on_way + here) + arriving >= state.capacity:
        return True
    if whole_queue:
        # Room for the call's whole queue and one more, not just its oldest (20 x 5): those left
        # behind start over with their wait already spent (seen: a car kept plain down through
        # floor 1's down queue of 2 boarded at 3 and 2, took one at 1 and left the other to a car
        # 122 s away), and a plain car with room for just the queue fills with a call lit on its
        # way during the step (seen: one with 7 of 8 aboard, committed to a down call at 1).
        off = dropped + car.car_calls[c.floor]  # its riders for the call's floor get off first
        if car.load - off + sum(state.waiting[g] for g in on_way + here) + arriving \
                + queue_share(state, c.floor, c.direction) >= state.capacity:
            return True
    calls = set(car_call_floors(car)) | set(on_way)
    stops = sum(1 for g in calls if (g - p) * m > 0 and (c.floor - g) * m > 0)
    steps = abs(c.floor - p) * tpf + (stops + 1) * dw + 1
    return steps * state.step_s > slack_s
