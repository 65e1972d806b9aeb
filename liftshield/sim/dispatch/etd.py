"""ETD (estimated time to destination) group control.

Each hall call is assigned to one car: the car minimising
    ETA of that car to the call along its collective sweep
  + the delay the extra stop imposes on its riders and on the calls it already holds,
  + a penalty when the car is (nearly) full.
Assignments persist until the call is served (the button goes dark), and a call moves to another
car only when that car is better by a clear margin (no thrash). Each car's target is the first stop
of its sweep; cars with nothing to do park by the estimated traffic context (lobby in the morning,
spread over the shaft otherwise).
"""

from __future__ import annotations

from ..config import BuildingConfig
from ..context import EVENING, LUNCH, MORNING, ContextEstimator
from ..state import DOWN, IDLE, UP, BuildingState, CarState
from .base import car_call_floors, hold_floor

Call = tuple[int, int]  # (floor, direction)
REASSIGN_MARGIN_STEPS = 6.0  # a call changes car only if the new one is this much sooner (12 s)
FULL_PENALTY_STEPS = 60.0


def sweep(position: float, direction: int, stops: list[Call]) -> list[Call]:
    """Order stops the way a collective car serves them: ahead in its direction (riders'
    destinations and same-direction calls), then the opposite-direction calls on the way back,
    then same-direction calls behind it. Car calls carry direction IDLE."""
    if not stops:
        return []
    d = direction
    if d == IDLE:  # idle: head for the nearest stop first
        f0 = min(stops, key=lambda s: (abs(s[0] - position), s[0]))[0]
        d = UP if f0 > position else DOWN if f0 < position else UP
    ahead = sorted((s for s in stops if (s[0] - position) * d >= 0 and s[1] in (d, IDLE)),
                   key=lambda s: s[0] * d)
    back = sorted((s for s in stops if s[1] == -d or (s[1] == IDLE and (s[0] - position) * d < 0)),
                  key=lambda s: -s[0] * d)
    behind = sorted((s for s in stops if s[1] == d and (s[0] - position) * d < 0),
                    key=lambda s: s[0] * d)
    return ahead + back + behind


def etas(position: float, stops: list[Call], tpf: int, stop_cost: float) -> list[float]:
    """Steps until each stop of an ordered route is reached (travel plus earlier stops' doors)."""
    out, p, t = [], position, 0.0
    for i, (f, _d) in enumerate(stops):
        t += abs(f - p) * tpf + (stop_cost if i else 0.0)
        out.append(t)
        p = f
    return out


class ETDDispatcher:
    def __init__(self, config: BuildingConfig | None = None):
        self.config = config or BuildingConfig()
        self.stop_cost = 1.0 + self.config.dwell_steps  # the stop step plus the dwell
        self.reset()

    def reset(self, seed: int = 0) -> None:
        self.assigned: dict[Call, int] = {}
        self.context = ContextEstimator(self.config)

    # -- cost model -------------------------------------------------------------------------
    def _stops(self, state: BuildingState, car_index: int, extra: Call | None = None) -> list[Call]:
        car = state.cars[car_index]
        stops: list[Call] = [(f, IDLE) for f in car_call_floors(car)]
        stops += [c for c, i in self.assigned.items() if i == car_index]
        if extra is not None:
            stops.append(extra)
        return stops

    def _cost(self, state: BuildingState, car_index: int, call: Call) -> float:
        car = state.cars[car_index]
        tpf = self.config.ticks_per_floor
        base = self._stops(state, car_index)
        with_call = sweep(car.position, car.direction, base + [call])
        t_with = dict(zip(with_call, etas(car.position, with_call, tpf, self.stop_cost)))
        base_route = sweep(car.position, car.direction, base)
        t_base = dict(zip(base_route, etas(car.position, base_route, tpf, self.stop_cost)))
        riders_per_call = car.load / max(1, sum(car.car_calls))
        delay = 0.0
        for stop, t0 in t_base.items():
            extra = t_with[stop] - t0
            if extra > 0:
                weight = riders_per_call if stop[1] == IDLE else max(1, state.waiting[stop[0]])
                delay += extra * weight
        cost = t_with[call] + delay
        expected = car.load + sum(state.waiting[f] for f, d in base if d != IDLE)
        if expected >= self.config.capacity:
            cost += FULL_PENALTY_STEPS
        return cost

    # -- decision ---------------------------------------------------------------------------
    def decide(self, state: BuildingState) -> list[int]:
        self.context.update(state)
        lit = {(f, UP) for f in range(state.n_floors) if state.hall_up[f]}
        lit |= {(f, DOWN) for f in range(state.n_floors) if state.hall_down[f]}
        self.assigned = {c: i for c, i in self.assigned.items() if c in lit}
        waits = {(f, UP): state.wait_up[f] for f in range(state.n_floors)}
        waits.update({(f, DOWN): state.wait_down[f] for f in range(state.n_floors)})
        n = len(state.cars)
        for call in sorted(lit, key=lambda c: (-waits[c], c)):  # oldest first
            current = self.assigned.pop(call, None)
            costs = [self._cost(state, i, call) for i in range(n)]
            best = min(range(n), key=lambda i: (costs[i], i))
            if current is not None and costs[current] <= costs[best] + REASSIGN_MARGIN_STEPS:
                best = current
            self.assigned[call] = best
        targets: list[int | None] = []
        for i, car in enumerate(state.cars):
            route = sweep(car.position, car.direction, self._stops(state, i))
            targets.append(route[0][0] if route else None)
        return self._park(state, targets)

    def _park(self, state: BuildingState, targets: list[int | None]) -> list[int]:
        idle = [i for i, t in enumerate(targets) if t is None]
        if not idle:
            return targets  # type: ignore[return-value]
        nf, k = state.n_floors, self.context.pattern_index()
        busy_at = {t for t in targets if t is not None}
        if k == MORNING:
            homes = [0] * len(idle)  # every idle car back to the lobby
        else:
            # Spread over the shaft; at lunch one car waits at the lobby; in the evening the
            # spread covers the upper floors, where the calls come from.
            lo = 1 if k == EVENING else 0
            m = len(idle)
            homes = [lo + round((j + 0.5) * (nf - lo) / m - 0.5) for j in range(m)]
            if k == LUNCH:
                homes[0] = 0
            homes = [min(nf - 1, max(0, h)) for h in homes]
        order = sorted(idle, key=lambda i: state.cars[i].position)
        for i, home in zip(order, sorted(homes)):
            car: CarState = state.cars[i]
            targets[i] = home if home not in busy_at or home == 0 else hold_floor(car)
        return targets  # type: ignore[return-value]
