"""The building and its step. The phases run in the order of docs/model.md (contract):

1. arrivals      -> `_arrive`
2. targets       -> `advance` (checked by `_check_targets` before phase 1 changes anything)
3. movement      -> `_move` (en-route stops decided in `_should_stop`)
4. exchange      -> `_exchange` (alight first, then board in arrival order, car's way only)
5. accounting    -> StepResult (reward parts) and the passenger ledger for metrics

Positions are kept in integer ticks (ticks_per_floor per floor) so a car lands on floors exactly.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from operator import add

from .config import BuildingConfig
from .state import (DOWN, IDLE, UP, BuildingState, CarState, ScratchBuildingState,
                    ScratchCarState)
from .targets import check_target, express_cars
from .traffic import Traffic

# Reward of the source chapter, per step.
WAIT_PENALTY, LONG_WAIT_PENALTY, LONG_WAIT_S = -1.0, -6.0, 60.0
DELIVERY_REWARD, MOVE_PENALTY_PER_FLOOR = 10.0, -0.1


@dataclass(frozen=True, slots=True)
class StepResult:
    reward: float
    delivered: int  # passengers who alighted at their destination this step
    boarded: int
    floors_moved: float  # summed over cars, this step only
    waiting: int  # passengers waiting after the step
    long_waiting: int  # of those, waited over 60 s


class Passenger:
    __slots__ = ("pid", "origin", "dest", "arrival", "board", "alight")

    def __init__(self, pid: int, origin: int, dest: int, arrival: int):
        self.pid, self.origin, self.dest, self.arrival = pid, origin, dest, arrival
        self.board = -1  # step of boarding, -1 while waiting
        self.alight = -1  # step of alighting, -1 until delivered


class Car:
    __slots__ = ("tick", "target", "direction", "dwell", "doors", "riders", "moved_steps", "load_moving",
                 "express")

    def __init__(self, tick: int):
        self.tick = tick
        self.target = tick
        self.direction = IDLE
        self.dwell = 0
        self.doors = False
        self.riders: list[Passenger] = []
        self.moved_steps = 0  # steps in which the car moved (for utilisation)
        self.load_moving = 0  # sum of load over those steps
        self.express = False  # this step: stop only for riders and the target, board only there


class Building:
    """One simulated building. `reset(seed)` then `step(targets)` once per 2 s step."""

    def __init__(self, config: BuildingConfig | None = None, traffic: str = "morning_rush",
                 log: dict | None = None):
        self.config = config or BuildingConfig()
        self.traffic_name = traffic
        self._log = log
        self.reset(0)

    # -- lifecycle ----------------------------------------------------------------------------
    def reset(self, seed: int) -> BuildingState:
        c = self.config
        self.seed = seed
        self.traffic = Traffic(c, self.traffic_name, seed, self._log)
        self.t = 0
        self.tpf = c.ticks_per_floor
        self.cars = [Car(c.start_floor * self.tpf) for _ in range(c.n_elevators)]
        self.queues: list[dict[int, deque[Passenger]]] = [
            {UP: deque(), DOWN: deque()} for _ in range(c.n_floors)]
        self._ups = [floor[UP] for floor in self.queues]
        self._downs = [floor[DOWN] for floor in self.queues]
        self._all_queues = self._ups + self._downs
        self.registered = {UP: [0] * c.n_floors, DOWN: [0] * c.n_floors}
        self.passengers: list[Passenger] = []
        self.energy_floors = 0.0
        return self.state()

    @property
    def done(self) -> bool:
        return self.t >= self.config.episode_steps

    # -- the step -----------------------------------------------------------------------------
    def step(self, targets) -> StepResult:
        return self._account(*self.advance(targets))

    def advance(self, targets) -> tuple[int, int, float]:
        """Phases 1-4 of the step, without the reward accounting (the shield's forward model
        needs only the passengers' fate): (delivered, boarded, floors moved) this step.
        Bad targets raise ValueError before anything changes, so a caller may catch and retry."""
        floors = self._check_targets(targets)
        express = express_cars(targets)
        self._arrive()
        tpf = self.tpf
        for i, (car, f) in enumerate(zip(self.cars, floors)):
            car.target = f * tpf
            car.express = i in express
        delivered = boarded = 0
        moved_ticks = 0
        for car in self.cars:
            moved, stop = self._move(car)
            moved_ticks += moved
            if stop:
                d, b = self._exchange(car)
                delivered += d
                boarded += b
        floors_moved = moved_ticks / self.tpf
        self.energy_floors += floors_moved
        self.t += 1
        return delivered, boarded, floors_moved

    def _arrive(self) -> None:
        for origin, dest in self.traffic.arrivals(self.t):
            p = Passenger(len(self.passengers), origin, dest, self.t)
            self.passengers.append(p)
            d = UP if dest > origin else DOWN
            self.queues[origin][d].append(p)
            self.registered[d][origin] += 1

    def _check_targets(self, targets) -> list[int]:
        """One floor per car by the one target rule (sim/targets.py), or ValueError."""
        n, nf = len(self.cars), self.config.n_floors
        try:
            seq = list(targets)
        except TypeError:
            raise ValueError(f"targets must be a sequence of {n} floors, got {targets!r}") from None
        if len(seq) != n:
            raise ValueError(f"targets must hold one floor per car ({n}), got {len(seq)}")
        for i, f in enumerate(seq):
            if not (type(f) is int and 0 <= f < nf):  # the common case, checked cheaply
                seq[i] = check_target(f, nf, f"car {i}")
        return seq

    def _move(self, car: Car) -> tuple[int, bool]:
        """Advance one car; return (ticks moved, whether it is stopped at a floor to exchange)."""
        if car.dwell > 0:  # doors still open from a stop: stay and keep exchanging
            car.dwell -= 1
            return 0, True
        tick, target = car.tick, car.target
        if tick == target:  # parked at its target floor: doors open to anyone there
            q = self.queues[tick // self.tpf]
            car.doors = bool(q[UP] or q[DOWN] or car.riders)
            return 0, car.doors
        car.direction = d = UP if target > tick else DOWN
        car.tick = tick = tick + d
        car.moved_steps += 1
        car.load_moving += len(car.riders)
        if tick % self.tpf == 0 and self._should_stop(car):
            car.dwell = self.config.dwell_steps
            return 1, True
        car.doors = False
        return 1, False

    def _should_stop(self, car: Car) -> bool:
        f = car.tick // self.tpf
        if car.tick == car.target:
            return True
        if any(p.dest == f for p in car.riders):
            return True
        if car.express:  # hall-call bypass: the queues on the way wait for another car
            return False
        return len(car.riders) < self.config.capacity and bool(self.queues[f][car.direction])

    def _service_direction(self, car: Car, f: int) -> int:
        """The way this stopped car serves: riders' way, else toward its target, else the oldest call's."""
        if car.riders:
            if car.direction != IDLE and any((p.dest - f) * car.direction > 0 for p in car.riders):
                return car.direction
            return UP if car.riders[0].dest > f else DOWN
        tf = car.target // self.tpf
        if tf != f:
            return UP if tf > f else DOWN
        q = self.queues[f]
        if car.direction != IDLE and q[car.direction]:
            return car.direction
        if q[UP] and q[DOWN]:
            return UP if q[UP][0].pid < q[DOWN][0].pid else DOWN
        return UP if q[UP] else DOWN if q[DOWN] else IDLE

    def _exchange(self, car: Car) -> tuple[int, int]:
        f = car.tick // self.tpf
        t = self.t
        stay = []
        for p in car.riders:
            if p.dest == f:
                p.alight = t
            else:
                stay.append(p)
        delivered = len(car.riders) - len(stay)
        car.riders = stay
        d = self._service_direction(car, f)
        boarded = 0
        if d != IDLE and not (car.express and car.tick != car.target):
            q = self.queues[f][d]
            room = self.config.capacity - len(stay)
            while q and room > 0:
                p = q.popleft()
                p.board = t
                stay.append(p)
                room -= 1
                boarded += 1
        car.direction = d if (stay or car.target != car.tick) else IDLE
        car.doors = True
        return delivered, boarded

    def _account(self, delivered: int, boarded: int, floors_moved: float) -> StepResult:
        waiting = long_waiting = 0
        limit = self.t - LONG_WAIT_S / self.config.step_s  # arrival before this = over 60 s
        for q in self._all_queues:
            if q:
                waiting += len(q)
                if q[0].arrival < limit:
                    for p in q:
                        if p.arrival >= limit:
                            break  # queues are in arrival order
                        long_waiting += 1
        reward = (WAIT_PENALTY * (waiting - long_waiting) + LONG_WAIT_PENALTY * long_waiting
                  + DELIVERY_REWARD * delivered + MOVE_PENALTY_PER_FLOOR * floors_moved)
        return StepResult(reward, delivered, boarded, floors_moved, waiting, long_waiting)

    # -- the snapshot -------------------------------------------------------------------------
    def state(self) -> BuildingState:
        return self._snapshot(BuildingState, CarState)

    def scratch_state(self) -> ScratchBuildingState:
        """The same snapshot as mutable look-alikes, cheaper to build: for the shield's forward
        model, which builds one per simulated step, reads it at once and keeps none."""
        return self._snapshot(ScratchBuildingState, ScratchCarState)

    def _snapshot(self, state_cls, car_cls):
        c, t, step_s, tpf = self.config, self.t, self.config.step_s, self.tpf
        nf = c.n_floors
        cars = []
        no_calls = (False,) * nf
        for car in self.cars:
            riders = car.riders
            if riders:
                calls = [False] * nf
                for p in riders:
                    calls[p.dest] = True
                calls = tuple(calls)
            else:
                calls = no_calls
            cars.append(car_cls(car.tick / tpf, car.direction, car.doors or car.dwell > 0,
                                 len(riders), calls))
        ups, downs = self._ups, self._downs
        return state_cls(
            t, t * step_s, step_s, nf, c.capacity, tuple(cars),
            tuple(map(bool, ups)), tuple(map(bool, downs)),
            tuple([(t - q[0].arrival) * step_s if q else 0.0 for q in ups]),
            tuple([(t - q[0].arrival) * step_s if q else 0.0 for q in downs]),
            tuple(map(add, map(len, ups), map(len, downs))),
            tuple(self.registered[UP]), tuple(self.registered[DOWN]))

    # -- copies: the shield's forward model and the rollout teacher build their worlds here --
    def clone(self, arrivals=None) -> "Building":
        """A copy at the current step that evolves alone: cars, riders and queues are copied
        (this building's passengers are never touched), arrivals come from `arrivals` (anything
        with `arrivals(step) -> [(origin, destination)]`; default none). The copy's ledger holds
        only the copied waiting and riding passengers, renumbered in their order here (so who is
        oldest stays who is oldest), and those who arrive in the copy after them."""
        b = Building.__new__(Building)
        b.config, b.traffic_name, b._log, b.seed = self.config, self.traffic_name, None, self.seed
        b.traffic = arrivals if arrivals is not None else _NO_ARRIVALS
        b.t, b.tpf = self.t, self.tpf
        copies: dict[int, Passenger] = {}

        def copy(p: Passenger) -> Passenger:
            q = copies[p.pid] = Passenger(p.pid, p.origin, p.dest, p.arrival)
            q.board = p.board
            return q

        b.cars = []
        for c in self.cars:
            n = Car(c.tick)
            n.target, n.direction, n.dwell, n.doors = c.target, c.direction, c.dwell, c.doors
            n.riders = [copy(p) for p in c.riders]
            n.moved_steps, n.load_moving = c.moved_steps, c.load_moving
            b.cars.append(n)
        b.queues = [{UP: deque(map(copy, fq[UP])), DOWN: deque(map(copy, fq[DOWN]))} for fq in self.queues]
        b._index_queues()
        b.passengers = [copies[k] for k in sorted(copies)]
        for i, p in enumerate(b.passengers):
            p.pid = i
        b.registered = {UP: list(self.registered[UP]), DOWN: list(self.registered[DOWN])}
        b.energy_floors = self.energy_floors
        return b

    @classmethod
    def from_snapshot(cls, config: BuildingConfig, t: int, cars, waiting, registered=None,
                      arrivals=None) -> "Building":
        """A building rebuilt from plain values (a snapshot and assumptions about what it does not
        hold): see `restore`."""
        b = cls(config, "quiet")
        b.restore(t, cars, waiting, registered, arrivals)
        return b

    def restore(self, t: int, cars, waiting, registered=None, arrivals=None) -> None:
        """Put this building in a given state at step t, in place (the shield's forward model
        reuses one building for every check). `cars`: per car (tick, direction, dwell, doors,
        rider destinations); `waiting`: (arrival, floor, direction, destination) per waiting
        passenger, oldest first (the ledger's pid order); `registered`: the kiosk counts
        (up, down) per floor; `arrivals` as for `clone` (default none)."""
        self.t = t
        self.traffic = arrivals if arrivals is not None else _NO_ARRIVALS
        self.energy_floors = 0.0
        nf = self.config.n_floors
        up, down = registered if registered is not None else ([0] * nf, [0] * nf)
        self.registered = {UP: list(up), DOWN: list(down)}
        self.cars = []
        for tick, direction, dwell, doors, dests in cars:
            car = Car(tick)
            car.direction, car.dwell, car.doors = direction, dwell, doors
            if dests:
                car.riders = [Passenger(-1, f, f, t) for f in dests]
                for p in car.riders:
                    p.board = t
            self.cars.append(car)
        for floor in self.queues:  # cleared in place: the building keeps views of these deques
            floor[UP].clear()
            floor[DOWN].clear()
        queues = self.queues
        self.passengers = passengers = []
        for pid, (arrival, f, d, dest) in enumerate(waiting):
            p = Passenger(pid, f, dest, arrival)
            passengers.append(p)
            queues[f][d].append(p)

    def _index_queues(self) -> None:
        self._ups = [floor[UP] for floor in self.queues]
        self._downs = [floor[DOWN] for floor in self.queues]
        self._all_queues = self._ups + self._downs

    def waiting_count(self) -> int:
        return sum(len(q) for q in self._all_queues)

    # -- ledger views (for metrics and tests; never shown to dispatchers) ---------------------
    def counts(self) -> dict[str, int]:
        waiting = sum(len(q) for floor in self.queues for q in floor.values())
        riding = sum(len(car.riders) for car in self.cars)
        delivered = sum(1 for p in self.passengers if p.alight >= 0)
        return {"spawned": len(self.passengers), "waiting": waiting, "riding": riding,
                "delivered": delivered}

    def utilisation(self) -> float:
        moved = sum(car.moved_steps for car in self.cars)
        load = sum(car.load_moving for car in self.cars)
        return load / (moved * self.config.capacity) if moved else 0.0


class _NoArrivals:
    def arrivals(self, step: int) -> list:
        return []


_NO_ARRIVALS = _NoArrivals()

