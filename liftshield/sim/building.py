"""The building and its step. The phases run in the order of docs/model.md (contract):

1. arrivals      -> `_arrive` (refused at once during a fire recall)
2. targets       -> `advance` (checked by `_check_targets` before phase 1 changes anything);
                    a car not in normal service gets the building's own target (`_own_target`)
3. movement      -> `_move` (en-route stops decided in `_should_stop`); `_move_special` for a
                    car not in normal service
4. exchange      -> `_exchange` (alight first, then board in arrival order, car's way only;
                    per-passenger time: `_budget`)
5. accounting    -> StepResult (reward parts) and the passenger ledger for metrics
6. faults        -> `_apply_faults`: the mode changes scheduled for the next step (sim/faults.py),
                    so the next snapshot shows them

Positions are kept in integer ticks (ticks_per_floor per floor) so a car lands on floors exactly.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from operator import add

from .config import BuildingConfig
from .faults import (DOOR_HOLD, FIRE_RECALL, INDEPENDENT, INSPECTION, NORMAL, OUT_OF_SERVICE,
                     RECALL_EXEMPT, STUCK, FaultPlan, FaultSchedule, random_schedule)
from .state import (DOWN, IDLE, UP, BuildingState, CarState, ScratchBuildingState,
                    ScratchCarState)
from .targets import check_target, deliver_cars, express_cars, express_ways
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
    __slots__ = ("pid", "origin", "dest", "arrival", "board", "alight", "left")

    def __init__(self, pid: int, origin: int, dest: int, arrival: int):
        self.pid, self.origin, self.dest, self.arrival = pid, origin, dest, arrival
        self.board = -1  # step of boarding, -1 while waiting
        self.alight = -1  # step of alighting at the destination, -1 until delivered
        # Step this passenger left without being delivered, -1 if not: `refused` (never boarded:
        # a fire recall cancelled or refused their hall call) or `evacuated` (put out of a car at
        # a floor not theirs: fire recall, inspection). Nobody is ever dropped from the ledger.
        self.left = -1


class Car:
    __slots__ = ("tick", "target", "direction", "dwell", "doors", "riders", "moved_steps", "load_moving",
                 "mode", "base", "fault", "credit", "express", "deliver", "way")

    def __init__(self, tick: int):
        self.tick = tick
        self.target = tick
        self.direction = IDLE
        self.dwell = 0
        self.doors = False
        self.riders: list[Passenger] = []
        self.moved_steps = 0  # steps in which the car moved (for utilisation)
        self.load_moving = 0  # sum of load over those steps
        self.mode = NORMAL  # sim/faults.py CAR_MODES: what the car does this step
        self.base = NORMAL  # its mode without a fire recall (its own fault's kind, or normal)
        self.fault = None  # the FaultEvent that set `base`, if any
        self.credit = 0.0  # passengers it may still move at this stop (per-passenger boarding time)
        self.express = False  # this step: stop only for riders and the target, board only there
        self.deliver = False  # this step (express): board nobody, not even at the target
        self.way = 0  # this step (express): the direction it serves at its target (0: the usual rule)


class Building:
    """One simulated building. `reset(seed)` then `step(targets)` once per 2 s step."""

    def __init__(self, config: BuildingConfig | None = None, traffic: str = "morning_rush",
                 log: dict | None = None, faults: FaultSchedule | None = None):
        self.config = config or BuildingConfig()
        self.traffic_name = traffic
        self._log = log
        c = self.config
        self.faults = (faults or FaultSchedule()).check(c.n_floors, c.n_elevators, c.step_s)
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
        # Faults: the scenario's, plus the config's random ones drawn from this seed alone.
        drawn = random_schedule(c.faults, c.n_elevators, c.step_s, c.episode_steps, seed)
        self._plan = FaultPlan(FaultSchedule(events=self.faults.events + drawn.events), c.step_s)
        self._recall = None
        self.recall_floor = -1  # the designated floor while a fire recall is on, else -1
        self.recall_steps = 0  # steps spent in fire recall
        self.down_car_steps = 0  # car-steps not in normal service
        self.mode_changes: list[tuple[int, str, str]] = []  # (car, was, now) at the last step
        self.overridden: list[int] = []  # cars whose command the last step overrode
        # (step, cars in normal service, fire recall on) from each step the count changed: what
        # the promise judged against a faulted run rests on (shield/promise.py judge_waits).
        self.service_changes: list[tuple[int, int, bool]] = [(0, c.n_elevators, False)]
        self._apply_faults()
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
        express, deliver, ways = express_cars(targets), deliver_cars(targets), express_ways(targets)
        self._arrive()
        tpf = self.tpf
        overridden = self.overridden = []
        for i, (car, f) in enumerate(zip(self.cars, floors)):
            if car.mode is NORMAL:
                car.target = f * tpf
                car.express = i in express
                car.deliver = i in deliver
                car.way = ways.get(i, 0)
            else:  # not in normal service: the building's own target, whatever the command said
                car.target = self._own_target(car) * tpf
                car.express = car.deliver = False
                car.way = 0
                overridden.append(i)
        delivered = boarded = 0
        moved_ticks = 0
        for car in self.cars:
            if car.mode is NORMAL:
                moved, stop = self._move(car)
            else:
                moved, stop = self._move_special(car)
            moved_ticks += moved
            if stop:
                d, b = self._exchange(car) if car.mode is NORMAL else self._exchange_special(car)
                delivered += d
                boarded += b
        floors_moved = moved_ticks / self.tpf
        self.energy_floors += floors_moved
        if overridden:
            self.down_car_steps += len(overridden)
        if self.recall_floor >= 0:
            self.recall_steps += 1
        self.t += 1
        if not self._plan.empty:
            self._apply_faults()
        elif self.mode_changes:
            self.mode_changes = []
        return delivered, boarded, floors_moved

    def _arrive(self) -> None:
        recall = self.recall_floor >= 0
        for origin, dest in self.traffic.arrivals(self.t):
            p = Passenger(len(self.passengers), origin, dest, self.t)
            self.passengers.append(p)
            if recall:  # hall calls are refused during a fire recall: counted, never queued
                p.left = self.t
                continue
            d = UP if dest > origin else DOWN
            self.queues[origin][d].append(p)
            self.registered[d][origin] += 1

    # -- phase 6: faults and service modes (sim/faults.py) ---------------------------------------
    def _apply_faults(self) -> None:
        """The mode changes scheduled for step self.t (repairs first, then new faults)."""
        t = self.t
        ends, starts = self._plan.at(t)
        changes = self.mode_changes = []
        if not ends and not starts:
            return
        for e in ends:
            if e.kind == FIRE_RECALL:
                if self._recall is e:
                    self._recall, self.recall_floor = None, -1
            elif self.cars[e.car].fault is e:
                car = self.cars[e.car]
                car.fault, car.base = None, NORMAL
        for e in starts:
            if e.kind == FIRE_RECALL:
                self._recall, self.recall_floor = e, e.floor
                for floor in self.queues:  # Phase I cancels every hall call: counted as refused
                    for q in floor.values():
                        for p in q:
                            p.left = t
                        q.clear()
            else:
                car = self.cars[e.car]
                car.fault, car.base = e, _MODE_NAMES[e.kind]
        recall = self.recall_floor >= 0
        for i, car in enumerate(self.cars):
            mode = FIRE_RECALL if recall and car.base not in RECALL_EXEMPT else car.base
            if mode != car.mode:
                changes.append((i, car.mode, mode))
                car.mode = mode
                car.credit = 0.0
                if mode is not NORMAL:
                    car.dwell = 0  # a door cycle in progress ends: the new mode decides the doors
                    car.doors = False
        k = sum(1 for car in self.cars if car.mode is NORMAL)
        if self.service_changes[-1][1:] != (k, recall):
            self.service_changes.append((t, k, recall))

    def _own_target(self, car: Car) -> int:
        """Where a car not in normal service goes (the command for it is overridden)."""
        mode, tpf = car.mode, self.tpf
        here = car.tick // tpf
        if mode is FIRE_RECALL:
            return self.recall_floor
        if mode is STUCK:
            return here  # unused: a stuck car does not move
        hold = here if car.tick % tpf == 0 else here + (1 if car.direction == UP else 0)
        if mode in (OUT_OF_SERVICE, INDEPENDENT) and car.riders:
            p = car.tick / tpf  # the nearest rider floor ahead, else the nearest
            dests = {r.dest for r in car.riders}
            ahead = [f for f in dests if (f - p) * car.direction > 0] if car.direction != IDLE else []
            return min(ahead or dests, key=lambda f: (abs(f - p), f))
        return hold

    def _move_special(self, car: Car) -> tuple[int, bool]:
        """Movement of a car not in normal service: no hall-call stops, no dwell of its own."""
        mode = car.mode
        if mode is STUCK:
            car.doors = False
            return 0, False
        tick, target = car.tick, car.target
        if tick == target:
            if mode in (FIRE_RECALL, DOOR_HOLD, INDEPENDENT):  # parked with doors held open
                car.doors = True
            else:  # out of service, inspection: open only to let riders out
                f = tick // self.tpf
                car.doors = any(p.dest == f for p in car.riders) or (mode is INSPECTION and bool(car.riders))
            if not car.riders:
                car.direction = IDLE
            return 0, car.doors
        car.direction = d = UP if target > tick else DOWN
        car.tick = tick + d
        car.moved_steps += 1
        car.load_moving += len(car.riders)
        car.doors = False
        if car.tick == target:
            return 1, self._move_special(car)[1]  # arrived: doors as a parked car's
        return 1, False

    def _exchange_special(self, car: Car) -> tuple[int, int]:
        """A car not in normal service boards nobody. Riders for this floor alight; at a fire
        recall's floor and at an inspection stop every other rider is put out too (evacuated)."""
        f = car.tick // self.tpf
        t = self.t
        budget = self._budget(car)
        out_all = car.mode in (FIRE_RECALL, INSPECTION)
        stay, delivered, used = [], 0, 0
        for p in car.riders:
            if (p.dest == f or out_all) and (budget is None or used < budget):
                used += 1
                if p.dest == f:
                    p.alight = t
                    delivered += 1
                else:
                    p.left = t
            else:
                stay.append(p)
        car.riders = stay
        self._spend(car, used, any(p.dest == f or out_all for p in stay))
        if not stay:
            car.direction = IDLE
        return delivered, 0

    def _budget(self, car: Car) -> int | None:
        """Passengers this stop may move this step (None: no limit, boarding takes no time)."""
        b = self.config.boarding_s_per_passenger
        if b <= 0:
            return None
        car.credit += self.config.step_s / b
        return int(car.credit + 1e-9)

    def _spend(self, car: Car, used: int, more: bool) -> None:
        """After an exchange with per-passenger time: keep the doors open while anyone is left
        to move (the door cycle is extended), else forget the unused time."""
        if self.config.boarding_s_per_passenger <= 0:
            return
        if more:
            car.credit -= used
            car.dwell = max(car.dwell, 1)
        else:
            car.credit = 0.0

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
        if car.express and car.way:
            # Sent for that call, or stopping on its sweep (Command.ways): that way only, so it
            # boards nobody who would take it away from where it goes next.
            return car.way if q[car.way] else IDLE
        if car.direction != IDLE and q[car.direction]:
            return car.direction
        if q[UP] and q[DOWN]:
            return UP if q[UP][0].pid < q[DOWN][0].pid else DOWN
        return UP if q[UP] else DOWN if q[DOWN] else IDLE

    def _exchange(self, car: Car) -> tuple[int, int]:
        f = car.tick // self.tpf
        t = self.t
        budget = self._budget(car)
        stay = []
        if budget is None:
            for p in car.riders:
                if p.dest == f:
                    p.alight = t
                else:
                    stay.append(p)
        else:  # per-passenger time: at most `budget` passengers move this step, alighting first
            used = 0
            for p in car.riders:
                if p.dest == f and used < budget:
                    p.alight = t
                    used += 1
                else:
                    stay.append(p)
            budget -= used
        delivered = len(car.riders) - len(stay)
        car.riders = stay
        d = self._service_direction(car, f)
        boarded = 0
        q = None
        room = self.config.capacity - len(stay)
        if d != IDLE and not (car.express and (car.tick != car.target or car.deliver)):
            q = self.queues[f][d]
            while q and room > 0 and (budget is None or boarded < budget):
                p = q.popleft()
                p.board = t
                stay.append(p)
                room -= 1
                boarded += 1
        if budget is not None:
            left = any(p.dest == f for p in stay) or bool(q and room > 0)
            self._spend(car, delivered + boarded, left)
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
                                 len(riders), calls, car.mode))
        ups, downs = self._ups, self._downs
        return state_cls(
            t, t * step_s, step_s, nf, c.capacity, tuple(cars),
            tuple(map(bool, ups)), tuple(map(bool, downs)),
            tuple([(t - q[0].arrival) * step_s if q else 0.0 for q in ups]),
            tuple([(t - q[0].arrival) * step_s if q else 0.0 for q in downs]),
            tuple(map(add, map(len, ups), map(len, downs))),
            tuple(self.registered[UP]), tuple(self.registered[DOWN]), self.recall_floor)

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
        b.faults, b._plan, b._recall, b.recall_floor = self.faults, self._plan, self._recall, self.recall_floor
        b.recall_steps, b.down_car_steps, b.mode_changes, b.overridden = 0, 0, [], []
        b.service_changes = [(self.t, *self.service_changes[-1][1:])]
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
            n.mode, n.base, n.fault, n.credit = c.mode, c.base, c.fault, c.credit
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

    def restore(self, t: int, cars, waiting, registered=None, arrivals=None, modes=None,
                recall_floor: int = -1) -> None:
        """Put this building in a given state at step t, in place (the shield's forward model
        reuses one building for every check). `cars`: per car (tick, direction, dwell, doors,
        rider destinations); `waiting`: (arrival, floor, direction, destination) per waiting
        passenger, oldest first (the ledger's pid order); `registered`: the kiosk counts
        (up, down) per floor; `arrivals` as for `clone` (default none); `modes`: per car its
        mode (default all normal), held as they are (a restored building has no fault schedule);
        `recall_floor`: a fire recall's designated floor, -1 for none."""
        self.t = t
        self._plan, self._recall, self.recall_floor = _NO_FAULTS, None, recall_floor
        self.mode_changes, self.overridden = [], []
        self.service_changes = [(t, len(cars) if modes is None else sum(m == NORMAL for m in modes),
                                 recall_floor >= 0)]
        self.traffic = arrivals if arrivals is not None else _NO_ARRIVALS
        self.energy_floors = 0.0
        nf = self.config.n_floors
        up, down = registered if registered is not None else ([0] * nf, [0] * nf)
        self.registered = {UP: list(up), DOWN: list(down)}
        self.cars = []
        for i, (tick, direction, dwell, doors, dests) in enumerate(cars):
            car = Car(tick)
            car.direction, car.dwell, car.doors = direction, dwell, doors
            if modes is not None and modes[i] != NORMAL:
                car.mode = car.base = _MODE_NAMES[modes[i]]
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
        """The ledger by where each passenger is; spawned = waiting + riding + delivered +
        evacuated + refused (conservation: nobody is lost)."""
        waiting = sum(len(q) for floor in self.queues for q in floor.values())
        riding = sum(len(car.riders) for car in self.cars)
        delivered = sum(1 for p in self.passengers if p.alight >= 0)
        evacuated = sum(1 for p in self.passengers if p.left >= 0 and p.board >= 0)
        refused = sum(1 for p in self.passengers if p.left >= 0 and p.board < 0)
        return {"spawned": len(self.passengers), "waiting": waiting, "riding": riding,
                "delivered": delivered, "evacuated": evacuated, "refused": refused}

    def utilisation(self) -> float:
        moved = sum(car.moved_steps for car in self.cars)
        load = sum(car.load_moving for car in self.cars)
        return load / (moved * self.config.capacity) if moved else 0.0


class _NoArrivals:
    def arrivals(self, step: int) -> list:
        return []


_NO_ARRIVALS = _NoArrivals()
_NO_FAULTS = FaultPlan(FaultSchedule(), 1.0)
# Mode names as the building's own interned constants (the step compares modes by identity).
_MODE_NAMES = {m: m for m in (NORMAL, OUT_OF_SERVICE, INDEPENDENT, INSPECTION, STUCK, DOOR_HOLD,
                              FIRE_RECALL)}

