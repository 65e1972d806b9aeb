"""The backup window: simulate the fallback forward from a snapshot (implicit Simplex): nearest-car,
or the plan fallback mode runs where that is another (`check(plan=...)`: ETD at 20 x 5).

The snapshot holds no passenger list, so the model rebuilds one from what the snapshot does hold,
under these stated assumptions (docs/shield.md):
- a floor's waiting count is split between its lit directions (half each, odd one up);
- behind each queue's oldest passenger (whose wait is known) the others arrived evenly spaced
  up to now, and their destinations spread evenly over the floors beyond in their direction;
- each lit car call has one rider and the rest of the load rides to the farthest call;
- a car with doors open still has its dwell ahead of it;
- new passengers keep arriving at each floor and direction at the rate the kiosks registered
  over the recent past (`rates`), spaced evenly, with destinations spread as above; they matter
  because they fill cars that would otherwise stop for the known passengers.
The simulation itself is the real step (`Building.advance`: the step without its reward
accounting), so stops, boarding and capacity follow the building's rules exactly, and nearest-car
decides on the building's own snapshot (`scratch_state`, the same fields as mutable look-alikes).
It runs on 12-22% of decisions, sometimes twice, so it is written for speed; tests/
test_forward_equivalence.py holds it to a plain reference, check by check.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ..sim.building import Building
from ..sim.config import BuildingConfig
from ..sim.dispatch.base import car_call_floors
from ..sim.dispatch.nearest import nearest_car_targets
from ..sim.state import DOWN, UP, BuildingState
from ..sim.targets import Command


def queue_share(state: BuildingState, f: int, d: int) -> int:
    """Passengers assumed waiting at floor f to go `d` (lit): the snapshot counts a floor's
    waiting passengers, not its queues, so a floor with both buttons lit is split half each (the
    odd one up), at least one each."""
    up, down = state.hall_up[f], state.hall_down[f]
    n = max(state.waiting[f], int(up) + int(down))
    if not (up and down):
        return n
    return (n + 1) // 2 if d == UP else n // 2 or 1


class _ExpectedArrivals:
    """Deterministic arrivals at given per-step rates per (floor, direction).

    The shield checks one snapshot twice with the same rates (the proposal, then nearest-car
    from now): each step's arrivals are kept and replayed while the rates and start stay the same."""

    def __init__(self, n_floors: int):
        self.n_floors = n_floors
        self._key = None
        self.set([0.0] * n_floors, [0.0] * n_floors, 0)

    def set(self, up: list[float], down: list[float], start: int) -> None:
        key = (tuple(up), tuple(down), start)
        if key == self._key:
            return  # same schedule: replay what is computed, extend from where it stopped
        self._key, self.start = key, start
        self._steps: list[list[tuple[int, int]]] = []  # arrivals of step start + i
        top = self.n_floors - 1
        # Only queues with a positive rate ever produce anyone: one entry each, up floors then
        # down floors, [rate, passengers banked (half a one to start), spawned so far, floor,
        # direction, floors beyond it in that direction].
        self._queues = [[r, 0.5, 0, f, d, (top - f) if d == UP else f]
                        for rates, d in ((up, UP), (down, DOWN)) for f, r in enumerate(rates) if r > 0]

    def arrivals(self, step: int) -> list[tuple[int, int]]:
        """Steps are asked in order from `start` (the forward loop); the list is not to be changed."""
        steps = self._steps
        while len(steps) <= step - self.start:
            steps.append(self._next())
        return steps[step - self.start]

    def _next(self) -> list[tuple[int, int]]:
        out = []
        for q in self._queues:
            q[1] += q[0]
            if q[1] < 1.0:
                continue
            _r, _acc, _n, f, d, span = q
            while q[1] >= 1.0:
                q[1] -= 1.0
                if span <= 0:
                    continue
                j = q[2] = q[2] + 1
                out.append((f, f + d * (1 + (j * 7919) % span)))  # spread destinations
        return out


@dataclass(frozen=True, slots=True)
class ForwardResult:
    ok: bool  # every known waiting passenger boards within the limit
    worst_wait_s: float  # the longest predicted wait (so far, when it failed early)
    steps: int  # steps simulated


class ForwardModel:
    def __init__(self, config: BuildingConfig):
        self.config = config
        self.sim = Building(config, "quiet")  # one building, restored from each snapshot checked
        self.arrivals = _ExpectedArrivals(config.n_floors)
        self._layout_of: BuildingState | None = None
        self._layout_cache: tuple[list[tuple], list[tuple]] = ([], [])

    def _layout(self, state: BuildingState) -> tuple[list[tuple], list[tuple]]:
        """The assumed cars and queues behind a snapshot, as plain values (`Building.restore`'s):
        per car (tick, direction, dwell, doors, rider destinations) and per waiting passenger
        (arrival, floor, direction, destination) in pid order. The last snapshot's is kept: the
        shield checks one snapshot twice (the proposal, then nearest-car from now)."""
        if state is self._layout_of:
            return self._layout_cache
        c = self.config
        tpf, now = c.ticks_per_floor, state.step
        cars = []
        for cs in state.cars:
            calls = car_call_floors(cs)
            far, dests = -1, []
            if calls:
                far = max(calls, key=lambda f: (abs(f - cs.position), f))
                dests = calls + [far] * max(0, cs.load - len(calls))
            cars.append((round(cs.position * tpf), cs.direction,
                         c.dwell_steps if cs.doors_open else 0, cs.doors_open, dests))
        pending = []  # (arrival, floor, direction, destination)
        top = state.n_floors - 1
        for f in range(state.n_floors):
            lit = [d for d, on in ((UP, state.hall_up[f]), (DOWN, state.hall_down[f])) if on]
            if not lit:
                continue
            for d in lit:
                k = queue_share(state, f, d)
                wait = state.wait_up[f] if d == UP else state.wait_down[f]
                first = now - round(wait / state.step_s)
                span = (top - f) if d == UP else f
                for j in range(k):
                    arrival = first + (j * (now - first)) // k
                    dest = f + d * (1 + (j * span) // k) if span else f
                    pending.append((arrival, f, d, min(top, max(0, dest))))
        pending.sort()
        self._layout_of, self._layout_cache = state, (cars, pending)
        return cars, pending

    def _load(self, state: BuildingState) -> None:
        cars, pending = self._layout(state)
        # Cars not in normal service keep their mode through the window (the snapshot holds no
        # repair times): the window never counts on a car the building drives.
        modes = [cs.mode for cs in state.cars]
        self.sim.restore(state.step, cars, pending, (state.registered_up, state.registered_down),
                         self.arrivals, modes if any(m != "normal" for m in modes) else None,
                         state.recall_floor)

    def check(self, state: BuildingState, first: list[int], limit_s: float,
              rates: tuple[list[float], list[float]] | None = None, hold_steps: int = 2,
              horizon_s: float | None = None, keep: dict[int, tuple[int, bool]] | None = None,
              plan: Callable[..., list[int]] | None = None) -> ForwardResult:
        """Apply `first` for hold_steps, then nearest-car (or `plan`), until every passenger waiting now has
        boarded (or horizon_s, default 1.5 x limit_s, has passed); report the longest wait seen,
        counting new arrivals too. ok when it stays within limit_s. `keep`: car -> (floor,
        express[, then]) for cars the shield drives (its commitments), driven there throughout
        (express as flagged) until they stand at it, then on to `then` if given (a car that
        delivers its riders before its call), with nearest-car working around them."""
        self._load(state)
        up, down = rates or ([0.0] * state.n_floors, [0.0] * state.n_floors)
        self.arrivals.set(up, down, state.step)
        b, step_s = self.sim, state.step_s
        known = len(b.passengers)
        horizon = int((horizon_s if horizon_s is not None else 1.5 * limit_s) / step_s)
        worst = 0.0
        steps = 0
        passengers, advance, snapshot = b.passengers, b.advance, b.scratch_state
        plan = plan or nearest_car_targets
        keep = dict(keep) if keep else keep  # released below as cars arrive: the caller's stays
        pending = 0  # passengers[:pending] have boarded (a boarded passenger stays boarded)
        while steps < horizon:
            while pending < known and passengers[pending].board >= 0:
                pending += 1
            if pending == known:
                break
            if keep:
                tpf = self.sim.tpf
                # A car standing at its floor is released, or sent on to its next one (a car
                # delivering its riders before its call: `(floor, express, call)`).
                for i, k in list(keep.items()):
                    if b.cars[i].tick == k[0] * tpf:
                        if len(k) > 2 and k[2] is not None:
                            keep[i] = (k[2], k[1])
                        else:
                            del keep[i]
                express = [i for i, k in keep.items() if k[1]]
                if steps < hold_steps:
                    advance(Command(first, express))
                else:
                    advance(Command(plan(snapshot(), {i: k[0] for i, k in keep.items()}), express))
            else:
                advance(first if steps < hold_steps else plan(snapshot()))
            steps += 1
        heads = [q[0].arrival for floor in b.queues for q in floor.values() if q]
        if heads:
            worst = (b.t - min(heads)) * step_s
        for p in b.passengers:
            if p.board >= 0:
                worst = max(worst, (p.board - p.arrival) * step_s)
        return ForwardResult(worst <= limit_s, worst, steps)
