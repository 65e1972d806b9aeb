"""ETD (estimated time to destination) group control.

Each hall call is assigned to one car: the car whose route cost rises least when the call joins
it. A route is the car's collective sweep over its stops (riders' destinations and the calls it
holds); its cost is the sum over those stops of the squared waiting time each would reach
(seconds so far + estimated time to arrival), riders' remaining ride counted at RIDER_WEIGHT.
So the cost of a call is its own estimated wait plus the delay it imposes on riders aboard and
on calls already assigned, and squaring makes an old call expensive to delay: the oldest calls
get direct service, which keeps the maximum wait down as well as the mean.

Assignments persist until the call is served (its button goes dark); a call moves to another car
only when that car is better by a clear margin (no thrash). An empty car may sweep either way
first, whichever costs less. Each car's target is the first stop of its route; cars with nothing
to do park by the estimated traffic context (lobby in the morning, spread otherwise).
"""

from __future__ import annotations

import math

from ..config import BuildingConfig
from ..context import EVENING, LUNCH, MORNING, ContextEstimator
from ..state import DOWN, IDLE, UP, BuildingState
from .base import car_call_floors, hold_floor

# A stop: (floor, direction, slot). Car calls carry direction IDLE. A hall call with more people
# behind it than a car holds gets one slot per carload, each assignable to its own car.
Call = tuple[int, int, int]
RIDER_WEIGHT = 0.5  # a minute of riding counts half a minute of waiting
REASSIGN_RATIO, REASSIGN_MARGIN = 1.25, 400.0  # move a call only if clearly cheaper (s^2)
FULL_PENALTY_S = 120.0  # treat a (nearly) full car as two minutes later for new calls


VIRTUAL = 2  # direction tag of an implied stop: where boarders of a call are expected to ride to
RIDE_SHARE = 0.75  # boarders are assumed to ride this share of the way to the end of the shaft


def implied_destination(floor: int, direction: int, n_floors: int) -> int:
    reach = (n_floors - 1 - floor) if direction == UP else floor
    return floor + direction * max(1, round(RIDE_SHARE * reach))


def sweep(position: float, direction: int, stops: list[Call], n_floors: int) -> list[Call]:
    """Order stops the way a collective car serves them: ahead in its direction (riders'
    destinations and same-direction calls), then the opposite-direction calls on the way back,
    then same-direction calls behind it. Each hall call implies a VIRTUAL stop where its boarders
    ride to, so the car is not assumed to turn back the moment it has picked them up."""
    if not stops:
        return []
    d = direction
    if d == IDLE:  # idle: head for the nearest stop first
        f0 = min(stops, key=lambda s: (abs(s[0] - position), s[0]))[0]
        d = UP if f0 >= position else DOWN
    # One pass (the shield's window plans with ETD every rollout step: this is its hot loop).
    ahead: list[Call] = []
    back: list[Call] = []
    behind: list[Call] = []
    for s in stops:
        kind, forward = s[1], (s[0] - position) * d >= 0
        if kind == IDLE:
            (ahead if forward else back).append(s)
        elif kind == d:
            (ahead if forward else behind).append(s)
        elif kind == -d:
            back.append(s)
    return _group(ahead, d, n_floors) + _group(back, -d, n_floors) + _group(behind, d, n_floors)


def _group(members: list[Call], sign: int, n_floors: int) -> list[Call]:
    """One leg of a sweep, in travel order, with the VIRTUAL stops its calls imply."""
    if not members:
        return members
    real = {s[0] for s in members}
    for s in members[:]:
        if s[1] == UP or s[1] == DOWN:
            f = implied_destination(s[0], s[1], n_floors)
            if f not in real:
                real.add(f)
                members.append((f, VIRTUAL, 0))
    members.sort(key=_floor, reverse=sign < 0)  # stable either way: same-floor stops keep their order
    return members


def _floor(s: Call) -> int:
    return s[0]


def turning_point(position: float, route: list[Call]) -> int | None:
    """The car's target: the last real stop before its route first reverses. The building stops
    the car on the way for riders and same-direction calls, so aiming past them loses nothing,
    while aiming at the first stop would leave an empty car free to turn away there."""
    real = [s[0] for s in route if s[1] != VIRTUAL]
    if not real:
        return None
    heading, last = 0.0, position
    for f in real:
        step = f - last
        if step != 0:
            if heading and (step > 0) != (heading > 0):
                return int(last)
            heading = step
        last = f
    return int(last)


class _FixedContext:
    """A traffic context held at one pattern (`ETDDispatcher.planner`)."""

    def __init__(self, pattern: int):
        self.pattern = pattern

    def pattern_index(self) -> int:
        return self.pattern


class ETDDispatcher:
    sticky = False  # a call keeps the car it is assigned to (`planner`'s copies)
    _calls_of = None  # the snapshot `_calls` were read from (none yet, in a new copy too)

    def __init__(self, config: BuildingConfig | None = None):
        self.config = config or BuildingConfig()
        self.stop_cost = 1.0 + self.config.dwell_steps  # the stop step plus the dwell
        self.reset()

    def reset(self, seed: int = 0) -> None:
        self.assigned: dict[Call, int] = {}
        self._calls_of = None  # the last episode's snapshot is not held
        self.context = ContextEstimator(self.config)

    def clone(self, context=None) -> "ETDDispatcher":
        """A copy of this dispatcher's memory (assignments, and the context unless `context` is
        given) that evolves alone (the rollout teacher's, the shield's window's)."""
        p = ETDDispatcher.__new__(ETDDispatcher)
        p.config, p.stop_cost = self.config, self.stop_cost
        p.assigned = dict(self.assigned)
        p.context = context if context is not None else self.context.clone()
        return p

    def planner(self) -> "ETDDispatcher":
        """A copy to plan a forward rollout with (the shield's backup window, where ETD is its
        fallback plan): the same assignments, the context fixed at the pattern it reads now (a
        rollout's arrivals are the model's, not the kiosks'). This dispatcher is left as it is."""
        p = self.clone(_FixedContext(self.context.pattern_index()))
        p.sticky = True  # each call costed once, when it is new: reconsidering every call each
        return p         # rollout step made a check ten times the cost of nearest-car's

    # -- cost model -------------------------------------------------------------------------
    def _route(self, state: BuildingState, i: int, stops: list[Call], waits: dict[Call, float],
               crowd: dict[Call, float]) -> tuple[float, list[Call]]:
        """Cheapest sweep of car i over stops, and its cost (s^2)."""
        car = state.cars[i]
        if not stops:
            return 0.0, []
        dirs = (UP, DOWN) if car.load == 0 else (car.direction,)
        best: tuple[float, list[Call]] | None = None
        step_s, tpf = self.config.step_s, self.config.ticks_per_floor
        rider_w = RIDER_WEIGHT * car.load / max(1, sum(car.car_calls))
        full = car.load >= self.config.capacity - 1
        late = FULL_PENALTY_S if full else 0.0
        stop_cost, position = self.stop_cost, car.position
        for d in dirs:
            route = sweep(position, d, stops, state.n_floors)
            cost, p, eta = 0.0, position, 0.0
            for j, stop in enumerate(route):  # eta: steps to the stop, travel and earlier stops' doors
                f, kind = stop[0], stop[1]
                eta += abs(f - p) * tpf + (stop_cost if j else 0.0)
                p = f
                if kind == VIRTUAL:
                    continue
                t = eta * step_s
                if kind == IDLE:
                    cost += rider_w * t * t
                else:
                    t += waits[f, kind] + late
                    cost += crowd[stop] * t * t
            if best is None or cost < best[0]:
                best = (cost, route)
        return best  # type: ignore[return-value]

    def _stops(self, state: BuildingState, i: int) -> list[Call]:
        # The riders' stops are read once per snapshot (`assign` asks for them per call and car).
        if self._calls_of is not state:
            self._calls_of, self._calls = state, [[(f, IDLE, 0) for f in car_call_floors(c)] for c in state.cars]
        return self._calls[i] + [c for c, k in self.assigned.items() if k == i]

    # -- decision ---------------------------------------------------------------------------
    def decide(self, state: BuildingState) -> list[int]:
        self.context.update(state)
        return self.assign(state)

    def around(self, state: BuildingState, reserved: dict[int, int] | None = None) -> list[int]:
        """`assign` with the `reserved` cars (car -> floor) sent to their floors: the signature of
        `nearest_car_targets`, so the shield runs and predicts either plan the same way."""
        reserved = reserved or {}
        return [reserved.get(i, t) for i, t in enumerate(self.assign(state, set(reserved)))]

    def assign(self, state: BuildingState, reserved: frozenset[int] | set[int] = frozenset()) -> list[int]:
        """The targets for a snapshot the context has seen. `reserved`: cars someone else drives
        (the shield's drives, when ETD is its fallback plan): like cars out of service they take no
        call, and their targets are the caller's to set."""
        nf, n = state.n_floors, len(state.cars)
        waits = {(f, UP): state.wait_up[f] for f in range(nf) if state.hall_up[f]}
        waits.update({(f, DOWN): state.wait_down[f] for f in range(nf) if state.hall_down[f]})
        # Passengers behind each call (a floor's count split over its lit buttons), dealt into
        # carload slots: a crowd at the lobby weighs more than one person upstairs.
        cap = self.config.capacity
        crowd: dict[Call, float] = {}
        for f, dd in waits:
            count = max(1.0, state.waiting[f] / (state.hall_up[f] + state.hall_down[f]))
            for j in range(math.ceil(count / cap)):
                crowd[(f, dd, j)] = min(cap, count - j * cap)
        # A car not in normal service takes no call: its assignments move the moment it leaves.
        out = {i for i, car in enumerate(state.cars) if car.mode != "normal"} | set(reserved)
        self.assigned = {c: i for c, i in self.assigned.items() if c in crowd and i not in out}
        # Each car's route cost and route for its stops as they stand, kept as calls move (none for
        # the cars out: they take no call and hold where they are). Priced when a call is costed
        # against it (None until then: a sticky planner's step with no new call prices nothing).
        base: list[float | None] = [0.0 if i in out else None for i in range(n)]
        routes: list[list[Call] | None] = [[] if i in out else None for i in range(n)]
        for call in sorted(crowd, key=lambda c: (-waits[c[:2]], c)):  # oldest first
            if self.sticky and call in self.assigned:
                continue
            current = self.assigned.pop(call, None)
            if current is not None:
                base[current] = routes[current] = None  # its stops changed
            # A car takes one carload of a call: slots of the same call go to different cars.
            holding = {k for c, k in self.assigned.items() if c[:2] == call[:2]}
            tried = [None if i in holding or i in out else
                     self._route(state, i, self._stops(state, i) + [call], waits, crowd) for i in range(n)]
            for i, t in enumerate(tried):
                if t is not None and base[i] is None:
                    base[i], routes[i] = self._route(state, i, self._stops(state, i), waits, crowd)
            costs = [math.inf if t is None else t[0] - base[i] for i, t in enumerate(tried)]
            best = min(range(n), key=lambda i: (costs[i], i))
            if math.isinf(costs[best]):
                continue  # more carloads than cars: the next free car takes it next step
            if current is not None and costs[current] <= costs[best] * REASSIGN_RATIO + REASSIGN_MARGIN:
                best = current
            self.assigned[call] = best
            base[best] += costs[best]
            routes[best] = tried[best][1]
        for i, route in enumerate(routes):
            if route is None:  # unpriced: its stops are as they stood; an empty car's way needs the cost
                stops = self._stops(state, i)
                car = state.cars[i]
                routes[i] = (self._route(state, i, stops, waits, crowd)[1] if car.load == 0
                             else sweep(car.position, car.direction, stops, nf))
        targets = [hold_floor(car) if i in out else turning_point(car.position, routes[i])
                   for i, car in enumerate(state.cars)]
        return self._park(state, targets)

    def assigned_calls(self) -> dict[tuple[int, int], list[int]]:
        """Each hall call (floor, direction) and the cars holding its slots."""
        out: dict[tuple[int, int], list[int]] = {}
        for (f, d, _slot), i in sorted(self.assigned.items()):
            out.setdefault((f, d), []).append(i)
        return out

    def _park(self, state: BuildingState, targets: list[int | None]) -> list[int]:
        idle = [i for i, t in enumerate(targets) if t is None]
        if not idle:
            return targets  # type: ignore[return-value]
        nf, k = state.n_floors, self.context.pattern_index()
        if k == MORNING:
            homes = [0] * len(idle)  # every idle car back to the lobby
        else:
            # Spread over the shaft; at lunch one car waits at the lobby; in the evening the
            # spread covers the upper floors, where the calls come from.
            lo = 1 if k == EVENING else 0
            m = len(idle)
            homes = [min(nf - 1, lo + round((j + 0.5) * (nf - lo) / m - 0.5)) for j in range(m)]
            if k == LUNCH:
                homes[0] = 0
        order = sorted(idle, key=lambda i: state.cars[i].position)
        for i, home in zip(order, sorted(homes)):
            targets[i] = home
        return targets  # type: ignore[return-value]
