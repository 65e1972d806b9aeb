"""The shield: a filter from (snapshot, proposed targets) to safe targets, Simplex style.

Rules, in priority order (docs/shield.md):
1. validity        - a bad or missing target becomes the nearest-car target for that car;
2. fallback mode   - the whole building runs nearest-car (entered on red flags, among them
                     proposals that make no progress for a car's riders, or when the backup
                     window fails; left after a minimum dwell once healthy again);
3. ride bound      - a car whose oldest car call is ride_guard_s old is sent to it;
4. max wait        - calls committed to a car early enough to board by the promised wait (and by
                     their floor's interval), the car driven express where a capture could make
                     it late (at 20 x 5 one car may hold several calls of one way on its sweep,
                     and a late call moves where the backup window predicts it helps);
5. service interval- floors with demand get a stop with room within the promised interval (a
                     floor down to its last able car committed to it early, held in reserve);
6. otherwise the proposal passes unchanged.
Rules 3-5 hold in both modes (in fallback mode nearest-car works around the cars they drive).
The bounds are the building's promise (`self.promise`, shield/promise.py), not the settings'
requested ones: where a requested bound cannot be derived for the shape, the promise says so.
All memory is in the instance and cleared by `reset()`; `observe` is idempotent per snapshot, so
`safe_actions` and `filter` can both read the same step.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

from ..sim.config import BuildingConfig
from ..sim.dispatch.base import car_call_floors, next_car_call
from ..sim.dispatch.etd import ETDDispatcher
from ..sim.dispatch.nearest import nearest_car_targets
from ..sim.state import IDLE, UP, BuildingState
from ..sim.targets import Command
from .commitments import (REASSIGN_GAIN_STEPS, Commitment, can_board, delivered_eta, detour_steps,
                          drive_target, eta_steps, needs_express, room_along, room_at, room_on_sweep,
                          route_eta, route_holds)
from .config import ShieldConfig
from .forward import ForwardModel, queue_share
from .mode import DecisionModule
from .promise import derive_promise, standing
from .records import (FALLBACK, FALLBACK_MODE, MAX_WAIT, POLICY_MODE, PROMISE, RIDE, SERVICE,
                      VALIDITY, Decision, Intervention)
from .validity import check_proposal


RATE_WINDOW_STEPS = 60  # the arrival rates the backup window assumes: the last two minutes
# Rule 5 commits a floor once this few cars can still stop there in time. Measured at 10 x 3
# (ETD, evening, seeds 3020..3059): 2 cost +3.1% of ETD's wait against +1.2% at 1, and every kept
# 10x3 case holds at 1 since the no-progress monitor and the stops on a committed car's sweep;
# every floor past the guard (3) cost +4%.
LAST_ABLE_CARS = 1
# A car heading away from an end of the shaft, its riders bound the other way, still counts as
# able to stop there (`Shield._able`) this few floors off: sent 6 floors back up with its riders,
# it left a queue at floor 4 waiting 100 s. Measured on the tuning sweep 16000..16039 and ETD on
# 3020..3059: unbounded 2 of 1280 over 120 s (ETD evening +1.80%); 2: 0 (+3.11%); 3: 0 (+1.70%);
# 4: 0 (+1.69%, worst 114 s against 108 s).
DETOUR_FLOORS = 3
# The most calls one car holds on its sweep (`Shield._stack_on`, 20 x 5 only; not tuned).
MAX_STACK = 3
# The window's rescue (`Shield._rescue`, 20 x 5 only; not tuned): the most urgent calls tried each
# step, and the predicted gain in the worst wait a move must bring (no thrash on noise).
RESCUE_CALLS = 2
RESCUE_GAIN_S = 6.0


class Shield(DecisionModule):
    def __init__(self, config: BuildingConfig, shield_config: ShieldConfig | None = None):
        self.config = config
        self.settings = shield_config or ShieldConfig()
        s = self.settings
        self.forward = ForwardModel(config)
        # What this building is promised (shield/promise.py): the bounds the rules below keep.
        self.promise = derive_promise(config, s)
        self.max_wait_s = self.promise.max_wait_s
        self.service_interval_s = self.promise.service_interval_s
        # Rule 4's (max_wait) static guard: a call this old is committed whatever the cars' positions, since
        # even the worst drive (full shaft, a stop at every floor) then still arrives in time.
        # Negative on tall buildings: calls are then committed by the best car's ETA instead.
        self.guard_s = self.promise.guard_s
        self.ride_bound_s = self.promise.ride_bound_s
        # Rule 5 (service_interval) considers a floor once even the longest drive could make it late (from the
        # first second of demand when the drive bound alone exceeds the interval).
        self.service_guard_s = max(0.0, self.promise.service_guard_s)
        # The rolling-wait red flag scales with the bound where the requested one cannot hold.
        self.red_flag_wait_s = s.red_flag_wait_s * self.max_wait_s / s.max_wait_s
        # Where the promise leaves a static guard (calls are not committed on arrival: the default
        # building) the stricter commitment rules of session 5 apply: routes that cannot fill,
        # floors held in reserve, express cars delivering without boarding and serving their
        # call's way, no-progress proposals as a red flag. Where every call is committed on
        # arrival (20 x 5) they were measured worse and the earlier rules stand (docs/shield.md,
        # "Session 5").
        self.strict = not self.promise.commit_at_call
        self.shares = self.strict  # calls shared by committed cars (`_shares`), stops nearest first
        # Where every call is committed on arrival and committed cars run express (20 x 5): a car
        # the controller sends through several calls of one way may hold them all (`_stack_on`).
        self.stacking = not self.strict and self.promise.express
        # Fallback mode's plan around the drives (`_fallback_plan`): ETD where calls stack (20 x 5),
        # since there nearest-car around the drives let waits spent wholly in fallback mode pass
        # 120 s (session 24); nearest-car, the simpler plan, wherever it was measured to hold.
        self._etd = ETDDispatcher(config) if self.stacking and s.fallback_plan != "nearest" else None
        self.reset()

    # -- memory -------------------------------------------------------------------------------
    def reset(self) -> None:
        c, s = self.config, self.settings
        self.mode = POLICY_MODE
        self._mode_since = 0
        self._seen: tuple[int, float] | None = None
        self._planned: tuple[int, float] | None = None
        self.calls: dict[tuple[int, int], Commitment] = {}
        self.floors: dict[int, Commitment] = {}
        # A second car for a call whose queue outgrows its car's room (20 x 5, `_plan_overflow`).
        self.overflow: dict[tuple[int, int], Commitment] = {}
        self._call_since = [[None] * c.n_floors for _ in range(c.n_elevators)]
        self._last_service = [-math.inf] * c.n_floors
        self._loads = [0] * c.n_elevators
        self._registered: deque = deque(maxlen=RATE_WINDOW_STEPS + 1)
        self._bad: deque[bool] = deque(maxlen=s.invalid_window)
        self._turns: deque[bool] = deque(maxlen=s.invalid_window)
        self._waits: deque[float] = deque(maxlen=s.red_flag_window)
        self._repairs: deque[bool] = deque(maxlen=s.red_flag_window)
        self.fallback_steps = 0
        self.plain_steps = 0  # fallback steps run by the fallback plan alone (`_drives_help`)
        # `_drives_help`'s last: (step, nearest-car alone, that plan's predicted worst wait)
        self._verdict: tuple[int, bool, float] | None = None
        self._verdict_since = 0  # the step `_drives_help`'s verdict last flipped (or was first taken)
        self._nearest_now = False  # fallback_plan "best": nearest-car is the plan that runs (`_choose_plan`)
        self.switches = 0
        self._entries = 0
        self._last_entry = 0
        self._last_check: tuple[int, float] = (-10**9, 0.0)
        self._rescue_check: tuple[int, float] = (-10**9, 0.0)  # the same for `_rescue`
        self._pickups: dict[tuple[int, int], int] = {}  # calls picked up on a car's way (`_pickup_on`)
        self._then: dict[int, int] = {}  # set by `forced`
        # While the backup window keeps failing in policy mode: nearest-car-from-now's predicted
        # worst wait when it first failed (None while it passes).
        self._anchor: float | None = None
        # The promise as it stands with the cars in service (promise.standing); a change is
        # recorded (rule `promise`) in the next decision.
        self.standing = standing(self.promise, c.n_elevators)
        self._standing_key = (c.n_elevators, False)
        self._promise_records: list[Intervention] = []
        if self._etd is not None:
            self._etd.reset()

    def observe(self, state: BuildingState) -> None:
        """Update memory from a snapshot (once per snapshot; a step going back means a new episode)."""
        key = (state.step, state.time_s)
        if key == self._seen:
            return
        if self._seen is not None and state.step < self._seen[0]:
            self.reset()
        self._seen = key
        now = state.time_s
        for i, car in enumerate(state.cars):
            since = self._call_since[i]
            for f, on in enumerate(car.car_calls):
                if not on:
                    since[f] = None
                elif since[f] is None:
                    since[f] = now
            # A stop with room: doors open at the floor and room before or after the exchange
            # (a car that fills up at a long queue served it as far as anyone could).
            had_room = min(car.load, self._loads[i]) < state.capacity
            if car.at_floor and car.doors_open and had_room:
                self._last_service[int(car.position)] = now
            self._loads[i] = car.load
        self._waits.append(max(max(state.wait_up), max(state.wait_down)))
        if self._etd is not None:
            self._etd.context.update(state)  # every step: the traffic pattern ETD parks by
        self._registered.append((state.step, state.registered_up, state.registered_down))
        key = (state.cars_in_service(), state.fire_recall)
        if key != self._standing_key:
            self._standing_key = key
            self.standing = standing(self.promise, *key)
            # Fewer cars make every prospect worse whatever the policy does: the backup window's
            # anchored comparison (docs/shield.md) starts over from the new state.
            self._anchor = None
            self._promise_records.append(
                Intervention(PROMISE, -1, None, -1, self.standing.summary(), now))
        self._release(state)

    def wait_bound(self) -> float:
        """The wait bound the backup window and the red flags defend now: the promise as it
        stands (higher with cars out of service), the building's own while it is suspended."""
        b = self.standing.max_wait_s
        return self.max_wait_s if b is None else b

    def commitments(self) -> list[Commitment]:
        return [*self.calls.values(), *self.floors.values(), *self.overflow.values()]

    def _by_car(self) -> dict[int, list[Commitment]]:
        """Each car holding commitments (in car order) -> its commitments, calls first."""
        held: dict[int, list[Commitment]] = {}
        for k in self.commitments():
            held.setdefault(k.car, []).append(k)
        return dict(sorted(held.items()))

    # -- rules 4 and 5: commitments ----------------------------------------------------------
    @staticmethod
    def _oldest_arrival(state: BuildingState, f: int, d: int) -> int:
        return state.step - round(_wait(state, f, d) / state.step_s)

    def _release(self, state: BuildingState) -> None:
        for (f, d), c in list(self.calls.items()):
            lit = state.hall_up[f] if d == UP else state.hall_down[f]
            if not lit or self._oldest_arrival(state, f, d) != c.arrival_step:
                del self.calls[(f, d)]
        for f, c in list(self.floors.items()):
            if state.waiting[f] == 0 or self._last_service[f] > c.since_s:
                del self.floors[f]
        for (f, d), c in list(self.overflow.items()):
            lit = state.hall_up[f] if d == UP else state.hall_down[f]
            if not lit:
                del self.overflow[(f, d)]
            elif (f, d) not in self.calls:
                # Its call's car has boarded whom it could: the overflow car holds the call now.
                del self.overflow[(f, d)]
                self.calls[(f, d)] = replace(c, arrival_step=self._oldest_arrival(state, f, d),
                                             since_s=state.time_s)

    def _floor_gap(self, state: BuildingState, f: int) -> float:
        """Seconds floor f has had waiting demand without a stop with room (0 without demand)."""
        if state.waiting[f] == 0:
            return 0.0
        demand_since = state.time_s - max(state.wait_up[f], state.wait_down[f])
        return state.time_s - max(self._last_service[f], demand_since)

    def _eta(self, state: BuildingState, i: int, f: int, d: int) -> float:
        """eta_steps, plus a round trip of the shaft when the car must carry riders away from
        their floors to get there and the oldest of them reaches the ride guard first: rule 3
        would then turn the car back to them and the call would be left behind."""
        # The shield drives a committed car express wherever a capture could make it late
        # (needs_express) and it serves the call's way there (Command.ways): no capture penalty.
        e = eta_steps(state, self.config, i, f, d, True)
        car = state.cars[i]
        if not can_board(car, f, d, state.capacity):
            return e  # the estimate already delivers them first (drive_target), as rule 3 would
        if self._rides_out(state, i, f, e):
            e += 2 * (state.n_floors - 1) * self.config.ticks_per_floor
        return e

    def plan(self, state: BuildingState, base: list[int]) -> None:
        """Make and move commitments (once per snapshot). `base` is what the controller in charge
        (the policy, or nearest-car in fallback mode) sends each car to: a new commitment goes to
        a car already sent to the floor that can board there, if there is one, and only otherwise
        to the car with the best estimated arrival: the shield adds a promise, not a new plan."""
        if self._planned == self._seen:
            return
        self._planned = self._seen
        s, c = self.settings, self.config
        step_s, n = state.step_s, len(state.cars)
        # A car not in normal service takes no commitment, and those it held move off it now.
        out = {i for i, car in enumerate(state.cars) if car.mode != "normal"}
        busy = {k.car for k in self.commitments()} | out
        for key, k in list(self.calls.items()) + list(self.floors.items()):
            if k.car not in out:
                continue
            free = [i for i in range(n) if i not in busy]
            if not free:
                (self.calls if k.direction != IDLE else self.floors).pop(key)
                continue
            e, j = min((eta_steps(state, c, i, k.floor, k.direction), i) for i in free)
            k.reason = f"moved from car {k.car} ({state.cars[k.car].mode}) to car {j}; " \
                       + k.reason.split("; ")[-1]
            k.car = j
            busy.add(j)
        if s.enable_max_wait:
            for (f, d), k in self.calls.items():  # a held car that would now be late may move
                e = self._stack_eta(state, k)
                late = e * step_s + s.guard_margin_s > self._budget(state, k)
                if not late and can_board(state.cars[k.car], f, d, state.capacity):
                    continue
                free = [i for i in range(n) if i not in busy]
                if free:
                    e2, j = min((self._eta(state, i, f, d), i) for i in free)
                    # Not to a car that carries its riders away while the one holding it is in
                    # time (`stack_before_away`): a faster ETA is not worth their ride out and back.
                    if e2 + REASSIGN_GAIN_STEPS <= e and not (
                            s.stack_before_away and not late and _carries_away(state.cars[j], f)):
                        busy.add(j)
                        k.reason = f"moved from car {k.car} (ETA {e * step_s:.0f} s) to car {j} " \
                                   f"(ETA {e2 * step_s:.0f} s); " + k.reason.split("; ")[-1]
                        was, k.car = k.car, j
                        if not any(x.car == was for x in self.commitments()):
                            busy.discard(was)  # free again unless it holds a stack (`_stack_on`)
            at_call = self.promise.commit_at_call
            for f, d, w in state.hall_calls():  # oldest first
                if w < self.guard_s and not at_call:
                    break
                if (f, d) in self.calls:
                    continue
                way = "up" if d == UP else "down"
                held = self.floors.get(f)
                # Its other commitments, if any, floor stops on its way there (the call's floor the
                # farthest of its sweep), and only toward a call of that way: those stops serve the
                # way it goes on (`Command.ways`; seen: its stop at floor 3 on the way up boarded
                # a rider for 8, and the down call at 5 it took waited for the trip to 8 and back).
                alone = (self.strict and held is not None and all(
                    k.direction == IDLE and _on_way(state.cars[held.car], k.floor, f)
                    and (f - state.cars[held.car].position) * d > 0
                    for k in self.commitments() if k.car == held.car and k is not held))
                if alone and can_board(state.cars[held.car], f, d, state.capacity):
                    # The car already committed to stop at the floor takes the call too: a second
                    # car sent to the same floor is one fewer for the others. Not a car stopping
                    # there on its way to another commitment (`_along`): boarding this call's
                    # way could turn it from that one.
                    e = self._eta(state, held.car, f, d)
                    del self.floors[f]
                    self.calls[(f, d)] = Commitment(
                        f, d, held.car, self._oldest_arrival(state, f, d), state.time_s,
                        f"call {f} {way} waited {w:.0f} s, car {held.car} (stopping there) boards it"
                        f" in ~{w + e * step_s:.0f} s")
                    continue
                free = [i for i in range(n) if i not in busy]
                if self.shares:
                    # No car the controller sends there in time: a committed car that can take the
                    # call too, on the way to its commitments or (the other way at the same floor)
                    # just before it, before a free car sent there by the shield.
                    new = Commitment(f, d, -1, self._oldest_arrival(state, f, d), state.time_s, "")
                    budget = self._budget(state, new) - s.guard_margin_s
                    sent = [i for i in free if route_eta(state, c, i, base[i], f, d) is not None
                            and self._eta(state, i, f, d) * step_s <= budget]
                    if not sent:
                        j = self._shares(state, new, budget)
                        if j is not None:
                            new.car = j
                            new.reason = f"call {f} {way} waited {w:.0f} s, car {j} boards it on its way"
                            self.calls[(f, d)] = new
                            continue
                if not free and not self.strict:
                    if self.stacking:
                        # Every car committed: a car the controller sends there, else one whose
                        # own sweep boards this call in time too (`_stack_on`), else it waits for
                        # a car to free up (seen: a down call at 5 left 38 s uncommitted while a
                        # car committed to floor 1 passed it going down).
                        new = Commitment(f, d, -1, self._oldest_arrival(state, f, d), state.time_s, "")
                        j, how = self._stack_for(state, new, base, out, pickup=True)
                        if j is not None:
                            new.car = j
                            new.reason = f"call {f} {way} waited {w:.0f} s, car {j} ({how}) boards it on its sweep"
                            self.calls[(f, d)] = new
                        continue
                    break
                if not free:
                    # The wait comes before the interval: a car held for a floor's stop (rule 5)
                    # is taken for the call (the floor is committed again if still at risk).
                    # Not a car holding a call too: its floors' stops lie on its way to that call.
                    calls = {k.car for k in self.calls.values()}
                    # Nor a car whose stop, in time, is its floor's only one in time: the floor's
                    # call committed to a car late for its interval keeps rule 5 from committing
                    # the floor again (seen: a car with room held for floor 2's stop, a floor
                    # away, taken for a down call at 5, and floor 2 left to the late car: 92 s).
                    kept = {k.car for g, k in self.floors.items() if any(
                        x.floor == g and x.car != k.car and self._late(state, x) for x in self.calls.values())
                        and not self._late(state, k)}
                    held_for = {k.car: g for g, k in self.floors.items() if k.car not in calls | kept}
                    free = [i for i in held_for if i not in out]
                    if not free:
                        break
                    # In time first, and among those the car giving up the fewest other floors'
                    # stops: a stop held at the call's own floor is served by the call (seen: the
                    # car held for floor 8 taken for an up call at 2 whose floor's stop another
                    # car held, and floor 8 then went 94 s without one). Among late ones the
                    # soonest (seen: a car at the top delivering riders to 2 kept for floor 8's
                    # up call, its own stop there, ETA 130 s, over one due sooner: 126 s).
                    def rank(i):
                        e = self._eta(state, i, f, d)
                        late = e * step_s > budget
                        lost = 0 if late else sum(1 for g, k in self.floors.items() if k.car == i and g != f)
                        return late, lost, e, i
                    _late, _lost, e, best = min(rank(i) for i in free)
                    # Every floor it held goes (committed again if still at risk): a nearer floor
                    # stop would make it serve that floor's way first (seen: it boarded a down
                    # rider at floor 7 while committed to an up call at floor 8).
                    # Not a stop at the call's own floor that it passes first, unable to board
                    # the call's way yet (its riders go the other way): the stop serves the floor
                    # before the call does (seen: a car held for floor 4's stop, carrying a rider
                    # up past it, taken for floor 4's down call via floor 8, and floor 4 went 92 s
                    # without a stop).
                    keep = (not can_board(state.cars[best], f, d, state.capacity)
                            and self._able(state, best, f))
                    for g in [g for g, x in self.floors.items() if x.car == best and not (keep and g == f)]:
                        del self.floors[g]
                    free = [best]
                sent = [i for i in free if route_eta(state, c, i, base[i], f, d) is not None]
                pool = sent or free
                if self.shares:  # a car sent there late comes after a free car in time
                    pool = [i for i in pool if self._eta(state, i, f, d) * step_s <= budget] or free
                timely = []
                if self.stacking and not sent:
                    # At 20 x 5, among the cars in time, the fewest steps of waits and rides
                    # together: the ETA plus the steps it adds to the trips of riders it carries
                    # away (`detour_steps`). With every free car carrying riders away, the best ETA
                    # alone took riders for the lobby up to the top (seen at ETD's evening rush:
                    # trips 18% longer than ETD's own, 4 fewer delivered by the end).
                    slack = self.max_wait_s - w - s.guard_margin_s
                    timely = [(e_i + detour_steps(state, c, i, f), e_i, i) for i in free
                              if (e_i := self._eta(state, i, f, d)) * step_s <= slack]
                if timely:
                    _cost, e, best = min(timely)
                    if s.stack_before_away and _carries_away(state.cars[best], f):
                        # Its riders would ride out to the call and back: a committed car whose
                        # sweep boards the call in time takes it instead, as where no car is free.
                        new = Commitment(f, d, -1, self._oldest_arrival(state, f, d), state.time_s, "")
                        j, how = self._stack_for(state, new, base, out, pickup=False)
                        if j is not None:
                            new.car = j
                            new.reason = (f"call {f} {way} waited {w:.0f} s, car {j} ({how}) boards it on "
                                          f"its sweep (car {best} would carry its riders away)")
                            self.calls[(f, d)] = new
                            continue
                else:
                    if at_call and not sent:  # a car that would carry its riders away comes last
                        pool = [i for i in free if not _carries_away(state.cars[i], f)] or free
                    e, best = min((self._eta(state, i, f, d), i) for i in pool)
                if self.strict and e * step_s > budget:
                    # Late on the car left: a car holding one commitment that boards this call in
                    # time hands that commitment to it, where that one stays in time (seen: every
                    # car committed, an up call at 8 given to a car delivering a rider to the lobby,
                    # 128 s, while the car passing 8 on its way up held a down call at 6 that the
                    # other reached first).
                    k = self._exchange(state, f, d, best, budget)
                    if k is not None:
                        j, k.car = k.car, best
                        k.reason = f"moved from car {j} to car {best} (it takes call {f} {way}); " \
                                   + k.reason.split("; ")[-1]
                        best, e = j, self._eta(state, j, f, d)
                self.calls[(f, d)] = Commitment(
                    f, d, best, self._oldest_arrival(state, f, d), state.time_s,
                    f"call {f} {way} waited {w:.0f} s, car {best} boards it in ~{w + e * step_s:.0f} s")
                busy.add(best)
            if self.stacking:
                self._plan_overflow(state, busy, out)
            # A call the controller leaves waiting while a car stands idle (empty, parked where it
            # is told to stay) is given that car early: waiting for the guard would only let a
            # capture (a new call the other way at the floor) or a fill make it late.
            idle = [i for i in range(n) if i not in busy and _idle(state.cars[i], base[i])]
            for f, d, w in state.hall_calls():
                if w < s.idle_guard_s or not idle:
                    break
                if (f, d) in self.calls or any(route_eta(state, c, i, base[i], f, d) is not None
                                               for i in range(n)):
                    continue
                held = self.floors.get(f)
                if held is not None and can_board(state.cars[held.car], f, d, state.capacity):
                    # The car committed to stop there boards it (seen: an idle car at the lobby
                    # sent up to a down call at 9 that the car held for floor 9's stop was already
                    # on its way to, while an up call at 1 then waited for a car from the top:
                    # floor 1 went 94 s without a stop).
                    continue
                # Not a floor's last free car (`_last_free`): given early to a call, it leaves a
                # floor past its guard no car to commit (seen: two empty cars parked at the lobby,
                # floor 1's down queue 36 s without a stop, both given down calls at 7 and 9 in one
                # step; floor 1 waited for a car back from the top: 92 s).
                pool = [i for i in idle if not (self.strict and self._last_free(state, i, f, busy))]
                if not pool:
                    continue
                e, best = min((self._eta(state, i, f, d), i) for i in pool)
                way = "up" if d == UP else "down"
                self.calls[(f, d)] = Commitment(
                    f, d, best, self._oldest_arrival(state, f, d), state.time_s,
                    f"call {f} {way} waited {w:.0f} s with car {best} idle, it boards it in ~{w + e * step_s:.0f} s")
                busy.add(best)
                idle.remove(best)
            if self.shares:
                # A car committed to one way at a floor where the other way waits too takes both,
                # the way with the shorter run to the end of the shaft first, where both stay in
                # time: else it serves its way and leaves the other to wait for a car to free up
                # (seen: every car then left with riders the other way, a 122 s wait).
                for (f, d), k in list(self.calls.items()):
                    lit = state.hall_up if d == -1 else state.hall_down
                    if not lit[f] or (f, -d) in self.calls or any(
                            x.car == k.car and x.floor != f for x in self.commitments()):
                        continue
                    other = Commitment(f, -d, k.car, self._oldest_arrival(state, f, -d), state.time_s, "")
                    if self._pair(state, k.car, k, other):
                        way = "up" if -d == UP else "down"
                        other.reason = f"call {f} {way} waited {_wait(state, f, -d):.0f} s," \
                                       f" car {k.car} (committed there the other way) boards it too"
                        self.calls[(f, -d)] = other
        if s.enable_service_interval:
            covered = {f for f, _d in self.calls} | set(self.floors)
            gaps = sorted(((self._floor_gap(state, f), f) for f in range(state.n_floors)
                           if f not in covered and state.waiting[f] > 0), reverse=True)
            for gap, f in gaps:
                # Only a car that can stop with room without turning its riders away.
                free = [i for i in range(n) if i not in busy and self._able(state, i, f)]
                # No capable car is further than the drive bound: not yet at risk under the guard,
                # while a capable car stays one. Where the last ones are about to board riders
                # bound away (`_stays_able`: every car at once, seen at a rush's turn), the floor
                # is looked at now, under the guard, and committed if down to its last able car
                # (`strict` buildings). Measured on ETD's evening wait (3020..3059): +1.9%; every
                # such floor committed +4.8%; only those no car could be back at in time once
                # carried away (out to the end of the shaft and back) +3.1%.
                losing = self.strict and bool(free) and not any(_stays_able(state, i, base[i], f) for i in free)
                if gap < self.service_guard_s and not losing:
                    continue
                if not free:
                    # No free car: a committed car whose drive passes the floor stops there on
                    # its way, if that keeps both in time (several stops on one sweep). Not on
                    # tall buildings (every call committed on arrival): measured there, it left
                    # more cars turned from their calls than it saved floors.
                    j = self._along(state, f, gap) if self.strict else None
                    if j is not None:
                        k = next(k for k in self.commitments() if k.car == j)
                        self.floors[f] = Commitment(
                            f, IDLE, j, state.step, state.time_s,
                            f"floor {f} without a stop for {gap:.0f} s, car {j} stops there on its way to floor {k.floor}")
                    elif self.strict and gap >= self.service_guard_s and f in (0, state.n_floors - 1):
                        # Nor that, at an end of the shaft (no committed car's sweep passes it on
                        # the way: `_along` gives it only at its last step): a car able to stop
                        # there in time holding one call under its guard that another committed
                        # car boards on its way (`_shares`) hands the call to that car and takes
                        # the floor (seen: three empty cars at floor 8 each given a down
                        # call below as idle cars, floor 9's down call 16 s old; at its guard all
                        # were committed, the empty one ran on down, boarded riders for the lobby
                        # at 5, and floor 9 waited for a car from the lobby: 92 s).
                        got = self._freed(state, f, gap)
                        if got is not None:
                            e, j, k, m = got
                            k.car = m
                            k.reason = f"moved from car {j} to car {m} (on its way; car {j} takes floor {f}); " \
                                       + k.reason.split("; ")[-1]
                            self.floors[f] = Commitment(
                                f, IDLE, j, state.step, state.time_s,
                                f"floor {f} without a stop for {gap:.0f} s, car {j} stops in "
                                f"~{e * step_s:.0f} s; "
                                f"its call {k.floor} to car {m}")
                    continue
                sent = [i for i in free if route_eta(state, c, i, base[i], f, IDLE) is not None]
                eta = {i: eta_steps(state, c, i, f, IDLE, self.promise.express) for i in free}
                if self.strict:
                    # A car sent there late comes after a free car in time, as for calls (seen: a
                    # car boarding six riders at the lobby, sent to floor 9 at 48 s, judged the
                    # floor late and took it while two empty cars beside it were 20 s away).
                    sent = [i for i in sent if gap + eta[i] * step_s + s.guard_margin_s < self.service_interval_s]
                e, best = min((eta[i], i) for i in (sent or free))
                # A floor down to its last LAST_ABLE_CARS car(s) that can still stop there in time
                # is committed now (held in reserve: `_reserve`): an estimate that is fine can be
                # made late by the very next proposals (that car boarding riders bound away), and
                # then no car is left. Not on tall buildings, whose interval
                # leaves no static guard (every floor with demand would be committed at once).
                # Counted a step ahead, a car driven away a step further off: cars driven away
                # side by side go late in the same step, and none is left to commit then (seen:
                # two empty cars turned down together from floor 6, floor 9 left 94 s).
                away = {i: (base[i] - state.cars[i].position) * (f - state.cars[i].position) < 0 for i in free}
                able = sum(1 for i in free if gap + step_s + s.guard_margin_s
                           + (eta[i] + away[i]) * step_s < self.service_interval_s)
                # Every able car able only by the end-of-shaft detour (`_able`) and driven away
                # from the floor: past the guard it is committed now, before they are all out of
                # the detour's reach at once (seen: two cars turned down from floors 7 and 8 with
                # riders, floor 9 left to a car from the lobby: 92 s).
                fleeing = gap >= self.service_guard_s and bool(free) and all(
                    away[i] and not _passes(state.cars[i], f, state.capacity) for i in free)
                # Every able car lost in the next step (`_all_lost`): committed now, past the guard.
                doomed = gap >= self.service_guard_s and _all_lost(state, f, free, away, base, 1 / c.ticks_per_floor)
                last = (able <= LAST_ABLE_CARS or fleeing or doomed) and self.strict
                late = gap + e * step_s + s.guard_margin_s >= self.service_interval_s
                # Late on every free car: a committed car the controller sends there itself.
                j = self._sent_there(state, f, gap, base) if late and self.strict else None
                if j is not None:
                    self.floors[f] = Commitment(
                        f, IDLE, j, state.step, state.time_s,
                        f"floor {f} without a stop for {gap:.0f} s, car {j} (sent there) stops on its way")
                    continue
                if not late and gap < self.service_guard_s and self._wanted_past_guard(state, best, f, base, busy, covered):
                    continue  # an early stop only: the car is the last hope of a floor past its guard
                if last or late:
                    if late:
                        why = ""
                    elif able > LAST_ABLE_CARS and not fleeing:
                        why = "; every able car leaving its detour's reach or about to board riders bound away"
                    elif able > LAST_ABLE_CARS:
                        why = "; every able car leaving its detour's reach"
                    else:
                        why = "; the last car able to stop there in time" + (
                            ", every able car about to board riders bound away" if losing else "")
                    self.floors[f] = Commitment(
                        f, IDLE, best, state.step, state.time_s,
                        f"floor {f} without a stop for {gap:.0f} s, car {best} stops in ~{e * step_s:.0f} s{why}",
                        early=not late and gap < self.service_guard_s)
                    busy.add(best)

    def _plan_overflow(self, state: BuildingState, busy: set[int], out: set[int]) -> None:
        """A call whose queue, with the arrivals expected before its car gets there, outgrows the
        room that car will have gets a second car, the free one with the fewest steps of waits and
        rides (as a new call), driven as a call: those the first car leaves behind start over with
        their wait spent, and the car then nearest may be a round trip away (seen: a lobby queue of
        21 at a morning rush, boarded 8 at a time, its oldest left 134 s). Dropped once the room
        suffices; it takes over the call when the first car has boarded."""
        c, n = self.config, len(state.cars)
        up, down = self.arrival_rates()
        for (f, d), k in self.calls.items():
            car = state.cars[k.car]
            # Else it delivers its riders first.
            room = room_at(car, f, state.capacity) if can_board(car, f, d, state.capacity) else state.capacity
            rate = (up if d == UP else down)[f]
            coming = queue_share(state, f, d) + rate * self._eta(state, k.car, f, d)
            held = self.overflow.get((f, d))
            if coming <= room:
                if held is not None:
                    del self.overflow[(f, d)]
                continue
            if held is not None and state.cars[held.car].mode == "normal":
                continue
            free = [(self._eta(state, i, f, d) + detour_steps(state, c, i, f), i) for i in range(n)
                    if i not in busy and i not in out and state.cars[i].mode == "normal"
                    and can_board(state.cars[i], f, d, state.capacity)]
            if not free:
                continue
            _cost, j = min(free)
            way = "up" if d == UP else "down"
            self.overflow[(f, d)] = Commitment(
                f, d, j, self._oldest_arrival(state, f, d), state.time_s,
                f"call {f} {way}: {coming:.0f} waiting for car {k.car}'s room of {room}, car {j} takes the rest")
            busy.add(j)

    def _freed(self, state: BuildingState, f: int, gap: float):
        """A car j holding a single call k, able to stop at floor f with room in time for f's
        interval, and another committed car m that boards k on its way keeping its own
        (`_shares`): (ETA steps to f, j, k, m) for the soonest j, or None."""
        s, c, step_s = self.settings, self.config, state.step_s
        best = None
        for j, mine in self._by_car().items():
            if len(mine) != 1 or mine[0].direction == IDLE or state.cars[j].mode != "normal" \
                    or not self._able(state, j, f):
                continue
            e = eta_steps(state, c, j, f, IDLE, self.promise.express)
            if gap + e * step_s + s.guard_margin_s >= self.service_interval_s:
                continue
            k = mine[0]
            if _wait(state, k.floor, k.direction) + step_s > self.guard_s:
                continue  # only a call under its guard: committed early, rule 4 still takes it in time
            m = self._shares(state, k, self._budget(state, k) - s.guard_margin_s, skip=j)
            if m is not None and (best is None or e < best[0]):
                best = (e, j, k, m)
        return best

    def _last_free(self, state: BuildingState, i: int, f: int, busy: set[int]) -> bool:
        """Car i (free) is the last free car able to stop, in time, at a floor other than f that
        has gone past its service guard without a stop and that no commitment covers: taken for
        a call at f, it would leave rule 5 no car to commit that floor to."""
        s, step_s = self.settings, state.step_s
        covered = {g for g, _d in self.calls} | set(self.floors)
        for g in range(state.n_floors):
            if g == f or g in covered or state.waiting[g] == 0:
                continue
            gap = self._floor_gap(state, g)
            if gap < self.service_guard_s or not self._able(state, i, g):
                continue
            e = eta_steps(state, self.config, i, g, IDLE, self.promise.express)
            if gap + e * step_s + s.guard_margin_s >= self.service_interval_s:
                continue
            if not any(j != i and j not in busy and state.cars[j].mode == "normal" and self._able(state, j, g)
                       for j in range(len(state.cars))):
                return True
        return False

    def _wanted_past_guard(self, state: BuildingState, i: int, f: int, base: list[int],
                           busy: set[int], covered: set[int]) -> bool:
        """Car i is sent by the controller to another floor g past its service guard, not yet
        committed, able to stop there, and no other free car stays able for g: an early stop at
        f (rule 5 under the guard) would leave g none (seen: an empty car a floor short of floor
        8's up call turned back for floor 6's stop, 2 s old; floor 8's other able car boarded a
        rider bound down at 7 and floor 8 went 94 s without a stop)."""
        g = base[i]
        if g == f or g in covered or g in self.floors or not self._able(state, i, g):
            return False
        if self._floor_gap(state, g) < self.service_guard_s:
            return False
        return not any(j not in busy and j != i and self._able(state, j, g)
                       and _stays_able(state, j, base[j], g) for j in range(len(state.cars)))

    def _along(self, state: BuildingState, f: int, gap: float) -> int | None:
        """A car holding commitments whose next drive (to the nearest of them) passes floor f, or
        goes on to it the same way after that stop, able to stop there with room, in time for
        f's interval, with every one of its commitments still in time after the extra stop;
        the soonest, or None."""
        s, c, step_s = self.settings, self.config, state.step_s
        best = None
        for j, mine in self._by_car().items():
            car = state.cars[j]
            if car.mode != "normal":
                continue
            first = min(mine, key=lambda k: abs(car.position - k.floor))
            to = drive_target(state, first)
            way = (to > car.position) - (to < car.position)
            # At its riders' floor on the way to its first commitment it stops anyway, and serves
            # the way it goes on from there (seen: a car delivering a rider to floor 9, on its way
            # down to a call at 1, never held floor 9's stop; it was taken for a call at 3 half a
            # floor short of 9, and floor 9 went 92 s without a stop).
            at = f == to and to != first.floor
            if way == 0 or (f - car.position) * way <= 0 or (f == to and not at) \
                    or not _passes(car, f, state.capacity):
                continue
            before = (to - f) * way > 0  # on the way to `to`, else beyond it (served after it)
            served = (1 if first.floor > f else -1) if at else way
            # At the end of the shaft everyone waiting goes the one way it turns to (given only
            # at the last step it is in time: below).
            end_q = f == (state.n_floors - 1 if served > 0 else 0)
            if not end_q and not (state.hall_up if served > 0 else state.hall_down)[f]:
                # It serves the way it goes on there (`Command.ways`): a stop for a floor whose
                # queue goes the other way boards nobody (seen: floor 7's down queue passed by a
                # car stopping there on its way up, the stop taken for its service; 126 s).
                continue
            if not before and not at and (to != first.floor or first.direction == -way):
                # Beyond a rider's floor, or a call it boards the other way: it turns back there
                # (seen: floors 6 and 7 given to a car going up to a rider's floor at 4 on its
                # way down to a call at 2; it headed up while the call waited on).
                continue
            # Each stop on the sweep boards its queue: every later one must still find room (seen:
            # a car holding stops at floors 3, 2 and 1 filled at 3 and passed the others full).
            # The stop at f counts one more than waits there: the queue grows while the doors
            # stand open (seen: a car with 5 riders committed to floor 4's down call stopped at
            # floor 6 for its queue of 2, a third came, it left full and passed floor 4, whose
            # call went to a car that filled the same way: 108 s without a stop).
            if not room_along(state, car, [k.floor for k in mine] + [f], way, arriving=f):
                continue
            e = eta_steps(state, c, j, f, IDLE, True) + (0 if before or at else c.dwell_steps + 1)
            if gap + e * step_s + s.guard_margin_s >= self.service_interval_s:
                continue
            if end_q and gap + step_s + s.guard_margin_s + (e + 1) * step_s < self.service_interval_s:
                # The end of the shaft on a sweep to floor stops only once the car, driven away a
                # step, would be late: before that another car may still come (seen: floor 9 given
                # early to a car stopping at floor 4, the car then taken for a call at 6 and floor
                # 9 left to none: 108 s; given at last to a car stopping at floor 1 on its way up
                # from the lobby, while every car went up to down calls: 94 s without it).
                continue
            extra = (c.dwell_steps + 1) * step_s if before else 0.0
            # Riders boarded at f (its way: `Command.ways`) may ride to the end of the shaft: a
            # call the other way is boarded only after they are out, a stop at every floor out
            # and the run back (seen: a car committed to a down call at floor 7 stopped at 6,
            # boarded a rider for 9 and came back 18 s late).
            end = state.n_floors - 1 if served > 0 else 0
            turn = {id(k): abs(end - k.floor) * (2 * c.ticks_per_floor + c.dwell_steps + 1) * step_s
                    for k in mine if (before or at) and k.direction == -served}
            if all(self._eta(state, j, k.floor, k.direction) * step_s + extra + turn.get(id(k), 0.0)
                   + s.guard_margin_s <= self._budget(state, k) for k in mine):
                if best is None or e < best[0]:
                    best = (e, j)
        return None if best is None else best[1]

    def _sent_there(self, state: BuildingState, f: int, gap: float, base: list[int]) -> int | None:
        """A committed car the controller itself sends to floor f (its kept route to its call
        turns there), in time for f's interval, each of its commitments still in time after the
        stop (served on the way from f: no call the other way); the first, or None. Rule 5 gives
        it the floor's stop where every free car is late (seen: a car sent up to floor 9 on its
        way back to floor 8's down call, the floor given to a car 46 s off; the controller then
        turned the first back to 8, and floor 9 went 92 s without a stop)."""
        s, c, step_s = self.settings, self.config, state.step_s
        for j, mine in self._by_car().items():
            if base[j] != f or state.cars[j].mode != "normal":
                continue
            e = route_eta(state, c, j, f, f, IDLE)
            if e is None or gap + e * step_s + s.guard_margin_s >= self.service_interval_s:
                continue
            after = e + c.dwell_steps + 1  # the stop at f, then on to each commitment
            if all(k.floor != f and k.direction in (IDLE, (k.floor > f) - (k.floor < f))
                   and (after + abs(k.floor - f) * c.ticks_per_floor) * step_s + s.guard_margin_s
                   <= self._budget(state, k) for k in mine):
                return j
        return None

    def _exchange(self, state: BuildingState, f: int, d: int, i: int, budget_s: float) -> Commitment | None:
        """The single commitment of a car j that car i (free, late for call (f, d)) keeps in
        time, while j boards the call within `budget_s`: that of the soonest such j. Failing
        that (`strict`), where the call is late on its own wait on car i: j's call the other way
        at f, which car i boards in time for its wait (j's stop at f holds the floor's
        interval). Or None."""
        s, c, step_s = self.settings, self.config, state.step_s
        best = None
        other = None  # failing that, the other way's call at f (`strict` buildings)
        for j, mine in self._by_car().items():
            if j == i or len(mine) != 1 or state.cars[j].mode != "normal":
                continue
            k = mine[0]
            ej = self._eta(state, j, f, d)
            if k.direction == IDLE:
                ei = eta_steps(state, c, i, k.floor, IDLE, self.promise.express)
            else:
                ei = self._eta(state, i, k.floor, k.direction)
            if ej * step_s > budget_s:
                continue
            if ei * step_s + s.guard_margin_s <= self._budget(state, k):
                if best is None or ej < best[0]:
                    best = (ej, k)
            elif (self.strict and k.floor == f and k.direction == -d
                  and ei * step_s + s.guard_margin_s
                  <= self.max_wait_s - _wait(state, f, k.direction)
                  and (other is None or ej < other[0])):
                # The other way at the call's own floor, in time for its wait but not for the
                # floor's interval: j's stop there boards this call within `budget_s`, the
                # interval's too, so that stop is the floor's (seen: a car arriving up at floor 6,
                # committed to its down call, left the up queue to a car delivering three riders
                # from the top, 136 s; that car boarded the down call in 14 s, with the margin 22 s
                # against the interval's 20 s left and the wait's 50 s). Only where no exchange
                # keeps both.
                other = (ej, k)
        if best is None and other is not None:
            # ... and only for a call late on its own wait on car i: late on the interval alone,
            # the stop j makes at f for k holds that interval for it (seen: a car arriving up at
            # floor 2 for its up call handed it to a car bringing riders down, which took it 86 s).
            wait = _wait(state, f, d)
            if self._eta(state, i, f, d) * step_s + s.guard_margin_s > self.max_wait_s - wait:
                best = other
        return None if best is None else best[1]

    def _pair(self, state: BuildingState, j: int, a: Commitment, b: Commitment) -> bool:
        """Car j boards both ways at one floor in time (a and b: its calls there): the way with
        the shorter run to the end of the shaft first, then, its riders out to that end (a stop
        at every floor) and back, the other."""
        c, step_s, margin = self.config, state.step_s, self.settings.guard_margin_s
        run = lambda k: k.floor if k.direction == -1 else state.n_floors - 1 - k.floor  # noqa: E731
        first, second = sorted((a, b), key=run)
        car = state.cars[j]
        if car.mode != "normal" or not can_board(car, first.floor, first.direction, state.capacity):
            return False
        e = eta_steps(state, c, j, first.floor, first.direction, True)
        back = 2 * run(first) * c.ticks_per_floor + (run(first) + 1) * c.dwell_steps + 2
        return (e * step_s + margin <= self._budget(state, first)
                and (e + back) * step_s + margin <= self._budget(state, second))

    def _sweep_room(self, state: BuildingState, k: Commitment, stops) -> bool:
        """The car driven plain to commitment k, its nearest stop, boarding every queue of its
        travel way on the way and at k's floor, still has room at its later stops (`stops`) up to
        the last one past its guard (a call waited guard_s, a floor service_guard_s without a
        stop): a younger stop beyond has time for another car (seen: a car sent to floor 5's down
        call ran express for a down call at 1 lit 36 s, passed floor 7's down queue and left it to
        a car that came nearly full: 126 s)."""
        car = state.cars[k.car]
        p = car.position
        m = (k.floor > p) - (k.floor < p)
        tight = [x.floor for x in stops if x is not k and (
            self._floor_gap(state, x.floor) >= self.service_guard_s if x.direction == IDLE
            else _wait(state, x.floor, x.direction) >= self.guard_s)]
        if m == 0 or not tight:
            return True
        last = max(tight, key=lambda g: (g - p) * m)
        later = [x.floor for x in stops if x is not k and (last - x.floor) * m >= 0]
        lit = state.hall_up if m > 0 else state.hall_down
        on_way = [g for g in range(state.n_floors) if lit[g] and (g - p) * m > 0 and (k.floor - g) * m > 0]
        return room_along(state, car, on_way + [k.floor] + later, m)

    @staticmethod
    def _onward(k: Commitment, stops) -> int:
        """The way a car stopping for floor commitment k goes on to its next commitment (the
        car's `stops`, nearest first), or 0 (k a call, or no other floor)."""
        if k.direction != IDLE:
            return 0
        nxt = next((x for x in stops if x.floor != k.floor), None)
        return 0 if nxt is None else 1 if nxt.floor > k.floor else -1

    def _shares(self, state: BuildingState, new: Commitment, budget_s: float,
                skip: int | None = None) -> int | None:
        """A car holding commitments that can board call `new` in `budget_s` and still keep them
        all: its sweep passes the call's floor before its first commitment, the riders it
        boards there unable to bar the others (each the same way, a floor stop, or at the end of
        the shaft that way), or goes on to it beyond all of them; or it holds only the other
        way's call at the same floor and both stay in time (`_pair`). The soonest, or None."""
        s, c, step_s = self.settings, self.config, state.step_s
        f, d = new.floor, new.direction
        best = None
        for j, mine in self._by_car().items():
            car = state.cars[j]
            if j == skip or car.mode != "normal" or not can_board(car, f, d, state.capacity):
                continue
            e = eta_steps(state, c, j, f, d, True)
            if e * step_s > budget_s:
                continue
            if len(mine) == 1 and mine[0].floor == f and mine[0].direction == -d:
                if not self._pair(state, j, mine[0], new):
                    continue
            else:
                first = min(mine, key=lambda k: abs(car.position - k.floor))
                to = drive_target(state, first)
                # Its sweep to the call's floor (the call's way, or against it to an end of the
                # shaft, where nobody can be bound beyond).
                p = car.position
                m = 1 if f > p else -1
                last = state.n_floors - 1 if m > 0 else 0
                if f == p or not (d == m or f == last):
                    continue
                dropped = sum(1 for g in car_call_floors(car) if (g - p) * m > 0 and (f - g) * m >= 0)
                if (to - f) * m > 0:
                    # On its way to the first, every commitment beyond the call's floor.
                    if not all((k.floor - f) * m > 0 and (k.direction in (m, IDLE) or k.floor == last)
                               for k in mine):
                        continue
                    if (car.load - dropped + state.waiting[f] >= state.capacity
                            or not room_along(state, car, [k.floor for k in mine] + [f], m)):
                        continue  # its stops beyond need room after the call's queue boards
                    extra = (c.dwell_steps + 1) * step_s
                    if not all(self._eta(state, j, k.floor, k.direction) * step_s + extra + s.guard_margin_s
                               <= self._budget(state, k) for k in mine):
                        continue
                elif all((k.floor - p) * m > 0 and (f - k.floor) * m > 0 and k.direction in (m, IDLE)
                         for k in mine):
                    # Beyond all its commitments, on the same sweep: it goes on to the call after
                    # them: it serves the sweep's way at them, so only a lit call of that way
                    # boards (its whole floor's queue, at worst).
                    lit = state.hall_up if m > 0 else state.hall_down
                    queued = sum(state.waiting[k.floor] for k in mine if lit[k.floor])
                    if car.load - dropped + queued + state.waiting[f] >= state.capacity:
                        continue
                    e += len(mine) * (c.dwell_steps + 1)
                    if e * step_s > budget_s:
                        continue
                else:
                    continue  # not on its way in the call's way
            if best is None or e < best[0]:
                best = (e, j)
        return None if best is None else best[1]

    def _late(self, state: BuildingState, k: Commitment) -> bool:
        """Commitment k's car, driven there from now, misses its bound (with the margin)."""
        e = self._eta(state, k.car, k.floor, k.direction)
        return e * state.step_s + self.settings.guard_margin_s > self._budget(state, k)

    def _budget(self, state: BuildingState, k: Commitment) -> float:
        """Seconds left before commitment k's bound (the promised wait, or the service interval)."""
        interval = self.service_interval_s - self._floor_gap(state, k.floor)
        if k.direction == IDLE:
            return interval
        wait = self.max_wait_s - _wait(state, k.floor, k.direction)
        return min(wait, interval) if self._calls_keep_interval else wait

    @property
    def _calls_keep_interval(self) -> bool:
        """A call's stop is also its floor's stop (rule 5 leaves a floor with a committed call to
        rule 4): the call is late once either bound is at risk. Not where every call is
        committed on arrival (tall buildings): there the interval is the drive bound plus the
        margin, and each call would be driven at once (measured: +20% on ETD's evening wait)."""
        return self.settings.enable_service_interval and self.strict

    def _route_kept(self, state: BuildingState, k: Commitment, i: int, target: int) -> bool:
        """Whether car i's route to `target`, which serves k in time, may be kept: nothing boarded
        on the way can fill it, or k is young enough to be rescued (`strict` buildings only)."""
        return not self.strict or self._rescuable(state, k) or route_holds(state, i, target, k.floor)

    def _rescuable(self, state: BuildingState, k: Commitment) -> bool:
        """A call young enough that a drive from anywhere, seen a step late, still boards it in
        time (its wait short of the static guard): a route that might fill on the way is kept,
        since the commitment can still be driven when it does."""
        if k.direction == IDLE:
            return False
        w = _wait(state, k.floor, k.direction)
        # Held to its floor's interval too (`_budget`), it must be young against that one as well.
        return w + state.step_s <= self.guard_s and not (
            self._calls_keep_interval
            and self._floor_gap(state, k.floor) + state.step_s > self.service_guard_s)

    def _able(self, state: BuildingState, i: int, f: int) -> bool:
        """Car i can stop at floor f with room for rule 5: on a straight run keeping its riders'
        way (`_passes`), or (`strict` buildings) at an end of the shaft, on a detour its riders'
        ride bound allows: everyone waiting there goes the one way the car must go on, so it
        serves them whatever its riders' way (seen: three cars carried down riders up past the top
        floor's queue and none counted as able to stop there)."""
        car = state.cars[i]
        if _passes(car, f, state.capacity):
            return True
        toward = 1 if f > car.position else -1
        if (not self.strict or f not in (0, state.n_floors - 1) or car.load >= state.capacity
                or (car.direction == -toward and abs(f - car.position) > DETOUR_FLOORS)):
            return False  # not a car heading away, its riders' floors that way, unless close
        ages = [t for t in self._call_since[i] if t is not None]
        detour = 2 * abs(f - car.position) * self.config.ticks_per_floor * state.step_s
        return not ages or (state.time_s - min(ages) + detour + self.settings.guard_margin_s
                            < self.settings.ride_guard_s)

    def _rides_out(self, state: BuildingState, j: int, f: int, e: float) -> bool:
        """Car j, reaching floor f in `e` steps, carries riders away from their floors first and
        the oldest of them reaches the ride guard on the way: rule 3 then turns it back to them
        and f is left behind (`_eta` adds the round trip; a commitment is not moved to such a car,
        seen: floor 9's stop moved from an empty car a floor below it to a car half a floor above
        the lobby, sent to 9 with four riders for the lobby aboard 72 s; driven up, the ride
        guard turned it back at floor 6 and floor 9 went 92 s without a stop)."""
        ages = [t for t in self._call_since[j] if t is not None]
        return (bool(ages) and state.time_s - min(ages) + e * state.step_s >= self.settings.ride_guard_s
                and _carries_away(state.cars[j], f))

    def _reserve(self, state: BuildingState, k: Commitment, budget_s: float, target: int) -> bool:
        """A floor commitment's car may follow the controller (to `target`) while driving it
        there from where it will be next step, with a stop on the way, still fits: it can stop
        there with room (no rider bound away), the controller's target keeps it so, and its
        drive, a floor further and a dwell later, ends in time."""
        c = self.config
        if not (self._able(state, k.car, k.floor) and _stays_able(state, k.car, target, k.floor)):
            return False
        e = eta_steps(state, c, k.car, k.floor, IDLE, self.promise.express) + c.ticks_per_floor + c.dwell_steps + 1
        return e * state.step_s + self.settings.guard_margin_s < budget_s

    def _follows(self, state: BuildingState, i: int, k: Commitment, base: list[int],
                 moved: bool = False) -> bool:
        """Car i, driven to the controller's target `base[i]`, serves commitment k in time on a
        route that may be kept: nothing boarded on the way can fill the car (`_route_kept`), else
        the commitment could be lost on the way. `moved`: k would move to car i, which must then
        not carry its riders to the ride guard first (`_rides_out`) nor, where `_held_eta`
        says so, arrive later than the held car driven there itself."""
        s = self.settings
        # A route that turns beyond the call is judged turning at the end of the shaft unless the
        # call is young (`_rescuable`): a rider boarded on the way out takes it there (seen: sent
        # up to 8 past a down call at 4, it boarded a rider for 9 at 3).
        worst = self.strict and not self._rescuable(state, k)
        e = route_eta(state, self.config, i, base[i], k.floor, k.direction, worst)
        if e is None or e * state.step_s + s.guard_margin_s > self._budget(state, k) \
                or not self._route_kept(state, k, i, base[i]):
            return False
        if not moved:
            return True
        held = self._held_eta(state, k)
        return (held is None or e <= held) and not self._turned_by_guard(state, i, k, e)

    def _turned_by_guard(self, state: BuildingState, i: int, k: Commitment, e: float) -> bool:
        """k, moved to car i (there in `e` steps), would be left behind: the ride guard turns the
        car back to its riders first (`_rides_out`). At 20 x 5 too, since `_eta` counts that round
        trip: without it a call moved off such a car by its ETA came back to it the same step, as
        the controller's target (seen: a white-box policy kept floor 19's down call swinging
        between two cars, 128 s; 80 s with this)."""
        return (self.strict or self.stacking) and self._rides_out(state, i, k.floor, e)

    def _held_eta(self, state: BuildingState, k: Commitment) -> float | None:
        """Where every call is committed on arrival and committed cars run express (20 x 5): the
        steps k's car takes driven there itself, the most a car k moves to may take (`forced`)."""
        return self._stack_eta(state, k) if self.stacking else None

    # -- stacks: several calls of one way on one car's sweep (20 x 5) --------------------------
    @staticmethod
    def _sweep_order(ks: list[Commitment]) -> list[Commitment]:
        """Calls of one way in the order one sweep serves them: down calls from the top, up calls
        from the bottom (a car between them first runs to the farthest, express, then sweeps)."""
        return sorted(ks, key=lambda k: k.floor * k.direction)

    def _sweep_etas(self, state: BuildingState, j: int, ks: list[Commitment]) -> list[float]:
        """Steps until car j, driven by the shield along its sweep through ks (in order), boards
        at each: the first as `_eta` has it, then a dwell and the run to each next."""
        c = self.config
        e = self._eta(state, j, ks[0].floor, ks[0].direction)
        out = [e]
        for a, b in zip(ks, ks[1:]):
            e += c.dwell_steps + abs(b.floor - a.floor) * c.ticks_per_floor
            out.append(e)
        return out

    def _stack_eta(self, state: BuildingState, k: Commitment) -> float:
        """Steps until k's car boards k when the shield drives it: along its sweep where it holds
        several calls (`_stack_on`), else straight there."""
        mine = [x for x in self.calls.values() if x.car == k.car]
        if len(mine) < 2:
            return self._eta(state, k.car, k.floor, k.direction)
        order = self._sweep_order(mine)
        return self._sweep_etas(state, k.car, order)[order.index(k)]

    def _stack_for(self, state: BuildingState, k: Commitment, base: list[int], out, pickup: bool) -> tuple[int | None, str]:
        """A committed car to take call k on its sweep, and how: one the controller sends through
        it (`_stack_on` with `base`), else one whose own sweep boards it in time, else (`pickup`)
        one that picks it up on its way to its stack (`_pickup_on`). (None, "") if none."""
        j = self._stack_on(state, k, base, busy=out)
        if j is not None:
            return j, "sent there"
        j = self._stack_on(state, k, None, busy=out)
        if j is not None:
            return j, "on its way"
        if pickup and (j := self._pickup_on(state, k, busy=out)) is not None:
            self._pickups[(k.floor, k.direction)] = j
            return j, "on its way to its stack"
        return None, ""

    def _stack_on(self, state: BuildingState, k: Commitment, base: list[int] | None, busy) -> int | None:
        """A car holding calls of k's way only, that the controller's target sends through all of
        them and k in time (`_follows`; with `base` None, any such car), and that the shield's
        own express sweep would still board at every one in time, with room for each queue (and
        one more) after the earlier ones: the car to stack k on (the soonest), or None. The
        shield's sweep being in time is what lets it take the car back when the controller
        turns it away: the stack is then a drive like any other."""
        s, c, step_s = self.settings, self.config, state.step_s
        # Who arrives at each stop before the car does counts too, at the registered rates (seen:
        # a car at the top stacked with the lobby's up call and floor 1's filled up at the lobby,
        # and floor 1 waited 142 s).
        rates = self.arrival_rates()[0 if k.direction == UP else 1]
        best = None
        for j, mine in self._by_car().items():
            car = state.cars[j]
            if (j == k.car or j in busy or car.mode != "normal" or len(mine) >= MAX_STACK
                    or any(x.direction != k.direction or x.floor == k.floor for x in mine)
                    or any(x.car == j for x in self.floors.values())):
                continue
            order = self._sweep_order([*mine, k])
            m = car.direction
            if (m != IDLE and order[0] is k and (k.floor - car.position) * m < 0
                    and (order[1].floor - car.position) * m > 0):
                # Not a call behind a car running on to its stack: each one turns it back, and
                # the riders it boards there stop it on the way (seen: a car running up to an up
                # call at 18 took up calls at 4, 5 and 10 behind it one after another, each
                # judged in time, and 18 waited 170 s).
                continue
            etas = self._sweep_etas(state, j, order)
            if base is None:
                e = etas[order.index(k)]
            else:
                if not all(self._follows(state, j, x, base) for x in mine):
                    continue
                e = route_eta(state, c, j, base[j], k.floor, k.direction)
                if e is None or e * step_s + s.guard_margin_s > self._budget(state, k):
                    continue
            if any(t * step_s + s.guard_margin_s > self._budget(state, x) for x, t in zip(order, etas)):
                continue
            coming = [rates[x.floor] * t for x, t in zip(order, etas)]
            if not room_on_sweep(state, car, [x.floor for x in order], k.direction, coming):
                continue
            if best is None or e < best[0]:
                best = (e, j)
        return None if best is None else best[1]

    def _pickup_on(self, state: BuildingState, k: Commitment, busy) -> int | None:
        """A car running k's way to the far end of its calls of the other way (a down stack's
        top, say), with k's floor ahead of it on that run: it can board k on the way, carry those
        riders on (at worst to the end of the shaft, stopping for each), and come back to its
        calls. -> the car for which that keeps k and every call it holds in time, with room for
        k's queue (the soonest), or None. The ETA rules give a call only to a car whose calls are
        all of one way (`_stack_on`); at a 20-floor evening every car holds down calls and an up
        call waited for a car to free up (seen: an up call at 15 uncommitted 48 s while two
        empty cars ran up past it to their stacks, then 148 s)."""
        s, c, step_s = self.settings, self.config, state.step_s
        d, top = k.direction, (state.n_floors - 1 if k.direction == UP else 0)
        rates = self.arrival_rates()[0 if d == UP else 1]
        best = None
        for j, mine in self._by_car().items():
            car = state.cars[j]
            p = car.position
            if (j == k.car or j in busy or car.mode != "normal" or car.direction != d
                    or (k.floor - p) * d <= 0 or any(x.direction != -d for x in mine)
                    or any(x.car == j for x in self.floors.values())
                    or not can_board(car, k.floor, d, state.capacity)):
                continue
            order = self._sweep_order(mine)
            if (order[0].floor - k.floor) * d < 0:
                continue  # its calls start before k's floor: not on its way
            e = eta_steps(state, c, j, k.floor, d, True)
            if e * step_s + s.guard_margin_s > self._budget(state, k):
                continue
            if not room_on_sweep(state, car, [k.floor], d, [rates[k.floor] * e]):
                continue
            # Then k's riders to the end of the shaft at worst, a stop for each, and back.
            out_run = abs(top - k.floor)
            first = (e + c.dwell_steps + out_run * c.ticks_per_floor + min(state.capacity, out_run) * c.dwell_steps
                     + abs(top - order[0].floor) * c.ticks_per_floor)
            etas = self._sweep_etas(state, j, order)
            if any((first + t - etas[0]) * step_s + s.guard_margin_s > self._budget(state, x)
                   for x, t in zip(order, etas)):
                continue
            if best is None or e < best[0]:
                best = (e, j)
        return None if best is None else best[1]

    def _drive_stacks(self, state: BuildingState, base: list[int], out) -> None:
        """Cars holding several calls (20 x 5): kept on the controller's target while it serves
        every one of them in time, else driven along their sweep, to the first (the others ride
        with it). A call the car's target leaves behind first moves to a free car sent there
        in time, or to another car's stack. Cars done here are in `out`."""
        for j, mine in self._by_car().items():
            if j in out or len(mine) < 2 or any(k.direction == IDLE for k in mine):
                continue
            left = [k for k in mine if not self._follows(state, j, k, base)]
            if not left:
                out[j] = (base[j], MAX_WAIT, self._sweep_order(mine)[0].reason, False)
                continue
            held = {x.car for x in self.commitments()} | set(out)
            for k in left:
                m = next((m for m in range(len(state.cars)) if m not in held and state.cars[m].mode == "normal"
                          and self._follows(state, m, k, base, moved=True)
                          and route_holds(state, m, base[m], k.floor)), None)
                if m is None:
                    m = self._stack_on(state, k, base, busy=set(out))
                if m is not None:
                    k.reason = f"moved from car {j} to car {m} (sent there); " + k.reason.split("; ")[-1]
                    k.car = m
                    held.add(m)
            mine = [k for k in mine if k.car == j]
            if len(mine) < 2:
                continue  # a single call left: driven as any (`forced`)
            order = self._sweep_order(mine)
            first = order[0]
            to = drive_target(state, first)
            # Plain stops only while every stop of the sweep keeps its slack after them.
            etas = self._sweep_etas(state, j, order)
            slack = min(self._budget(state, x) - self.settings.guard_margin_s - (t - etas[0]) * state.step_s
                        for x, t in zip(order, etas))
            express = needs_express(state, self.config, first, to, slack, False)
            out[j] = (to, MAX_WAIT, first.reason, express)
            if to == first.floor:
                self._ways[j] = first.direction
            elif express:
                self._deliver_first(state, j, to)

    def _ride_for(self, state: BuildingState, k: Commitment, out) -> None:
        """Rule 3 drives k's car to its rider's floor (20 x 5). Where k lies on the way there, of
        the way it runs, it stops at k first. Else, where a queue at the rider's floor would take
        it away, it runs there express and boards only k's way when that floor lies on its way to
        k (`Command.ways`), nobody when k lies behind (`_deliver_first`): a plain stop boards
        whatever waits there and its riders can bar k's way (seen: sent to 16 for a rider aboard
        134 s, a car committed to floor 17's up call boarded a rider for the lobby there; the
        call waited 126 s)."""
        j = k.car
        f, rule, reason, _x = out[j]
        p = state.cars[j].position
        run = 1 if f > p else -1
        if (k.direction == run and (k.floor - p) * run > 0 and (f - k.floor) * run > 0
                and can_board(state.cars[j], k.floor, k.direction, state.capacity)):
            # k lies on the way, its way: its floor first, express, then on to the riders' floor
            # (seen: sent plain to the lobby through floor 5's down call, the car filled at 6
            # and passed it: 130 s).
            out[j] = (k.floor, rule, reason, True)
            self._ways.setdefault(j, k.direction)
            return
        toward = (f - p) * (k.floor - f) >= 0 and (k.floor - f) * k.direction >= 0
        # Only where a queue there would take it away: the way opposite to k's where it goes on
        # to k, the way it runs on where k lies behind.
        away = -k.direction if toward else run
        if not (state.hall_up[f] if away == UP else state.hall_down[f]):
            return
        out[j] = (f, rule, reason, True)
        if toward:
            self._ways.setdefault(j, k.direction)
        else:
            self._deliver_first(state, j, f)

    def _deliver_first(self, state: BuildingState, j: int, to: int) -> None:
        """Car j runs express to its riders' floor `to` before its call: it boards nobody there (a
        rider boarded could take it further), unless its riders already take it to the end of the
        shaft and the call of its way at this stop is past the static guard: whoever boards then
        gets off on that sweep (seen: a car stopped with room at floor 2 where a down call had
        waited 58 s, its own rider bound for the lobby, and left it; boarding at every such stop
        filled delivering cars at a rush and cost a floor its interval). At 20 x 5 too (seen: a car
        delivering a rider to 9 before its up call at 14 boarded floor 9's down queue, took it to
        the lobby first, and the call waited 138 s)."""
        car = state.cars[j]
        down = to < car.position
        wait = _wait(state, to, -1 if down else UP)
        if not (car.car_calls[0 if down else state.n_floors - 1] and wait >= max(0.0, self.guard_s)):
            self._delivering.add(j)

    def _swap(self, state: BuildingState, base: list[int], out) -> None:
        """Two cars each holding a single commitment that the controller's target does not serve
        (`_follows`), each sent to serve the other's in time, as a moved commitment must be: the
        commitments change cars and the controller keeps both (seen: ETD sent car 0 to floor 5
        and car 2 to floor 7 while the shield held them for 7 and 5, and drove car 0 to 7 for
        eight steps; ETD's evening wait on the tuning seeds 3020..3059 +2.37% -> +1.01%, on two
        fresh sets the same as without it, with fewer interventions). Not where
        every call is committed on arrival (20 x 5): the tuning falsifier found 12 waits over
        120 s against it there (worst 156 s), where the shield without it breaks 7 of those 12
        (docs/shield.md, "Session 14")."""
        single = {i: ks[0] for i, ks in self._by_car().items() if len(ks) == 1 and i not in out
                  and state.cars[i].mode == "normal" and not self._follows(state, i, ks[0], base)}
        for i, a in list(single.items()):
            if i not in single:
                continue  # swapped already
            for j, b in list(single.items()):
                if j <= i:
                    continue
                if self._follows(state, i, b, base, moved=True) and self._follows(state, j, a, base, moved=True):
                    a.car, b.car = j, i
                    for k, was in ((a, i), (b, j)):
                        k.reason = f"moved from car {was} to car {k.car} (swapped: each sent to the " \
                                   f"other's); " + k.reason.split("; ")[-1]
                    del single[i], single[j]
                    break

    def forced(self, state: BuildingState, base: list[int] | None = None) -> dict[int, tuple[int, str, str, bool]]:
        """Cars rules 3-5 drive this step: car -> (floor, rule, reason, express). A committed car
        whose `base` target (the controller's) already serves its call in time keeps that target;
        one the shield drives itself runs express where the promise says so (hall-call bypass:
        never captured on its way, so the express drive bound holds for it)."""
        out: dict[int, tuple[int, str, str]] = {}
        now, s = state.time_s, self.settings
        self._delivering = set()  # express cars sent to their riders' floors first: they board nobody
        self._ways: dict[int, int] = {}  # express cars stopping on a sweep: the way they serve there
        self._then: dict[int, int] = {}  # cars delivering their riders before their call: the call's floor
        if self.settings.enable_ride_guard:
            for i, since in enumerate(self._call_since):
                if state.cars[i].mode != "normal":
                    continue  # the building drives it: its riders wait for the repair
                ages = [(t, f) for f, t in enumerate(since) if t is not None]
                if ages:
                    t, f = min(ages)
                    if now - t >= self.settings.ride_guard_s:
                        out[i] = (f, RIDE, f"rider for floor {f} aboard for {now - t:.0f} s", False)
        if base is not None and self.strict:
            self._swap(state, base, out)
        if self.stacking:
            # A call picked up on a car's way (`_pickup_on`): driven there express, serving its way;
            # once boarded, its riders are delivered first (`_deliver_first`), then the stack.
            self._pickups = {key: j for key, j in self._pickups.items()
                             if key in self.calls and self.calls[key].car == j}
            for key, j in list(self._pickups.items()):
                k = self.calls[key]
                if not can_board(state.cars[j], k.floor, k.direction, state.capacity):
                    # It can no longer board that way there (a rider bound the other way, or
                    # full): the call is committed again from scratch next step, never held to a
                    # car that would stand there with it (seen: 100 s at the floor).
                    del self._pickups[key], self.calls[key]
                elif j not in out and state.cars[j].mode == "normal":
                    out[j] = (k.floor, MAX_WAIT, k.reason, True)
                    self._ways[j] = k.direction
        if base is not None and self.stacking:
            self._drive_stacks(state, base, out)
        # A car holding several commitments (stops on one sweep: `_along`) is driven to its
        # call first, else to the nearest floor.
        ks = self.commitments()
        stops: dict[int, list[Commitment]] = {}
        if self.shares:
            # The nearest stop on a car's sweep first (`_along` put its floor stops on the way to
            # its call): a floor stop is served the way the car goes on (Command.ways), so it boards
            # nobody bound away from the next commitment (seen, when it served the floor's own way:
            # a down rider boarded at floor 7 while committed to an up call at floor 8).
            # At one floor, the way with the shorter run to the end of the shaft first (`_shares`),
            # unless the car can no longer board that way: then the way it can (seen: a car
            # committed both ways at floor 6 boarded a rider for the lobby above it and, driven
            # for the up call, delivered him first, passing the down call at 60 s).
            ks.sort(key=lambda k: (abs(state.cars[k.car].position - k.floor),
                                   not can_board(state.cars[k.car], k.floor, k.direction, state.capacity),
                                   0 if k.direction == IDLE
                                   else k.floor if k.direction == -1 else state.n_floors - 1 - k.floor))
            for k in ks:
                stops.setdefault(k.car, []).append(k)
        for k in ks:
            if k.car in out:
                if self.stacking and out[k.car][1] == RIDE and k.direction != IDLE:
                    self._ride_for(state, k, out)
                continue
            if base is not None:
                budget = self._budget(state, k)
                if self._follows(state, k.car, k, base):
                    way = self._onward(k, stops.get(k.car, ()))
                    if way and base[k.car] == k.floor:
                        # A stop on the sweep to its other commitments: served the way it goes on.
                        self._ways[k.car] = way
                    # Sent straight to its call, it runs express where the shield's own drive
                    # would (`needs_express`): a call lit on the way during the step stops a plain
                    # car before the next decision (seen: sent up to floor 8's down call with 34 s
                    # to spare, it stopped at 2 for an up call lit meanwhile, boarded a rider for 9
                    # and left floor 8 92 s without a stop). Or where, as for the shield's own
                    # drive (`_sweep_room`), a plain run boarding the queues on the way would leave
                    # no room at a later stop of its sweep past its guard (seen: a car at 9 held
                    # for floors 6 and 5 took floor 7's down call on its way, was kept plain on the
                    # controller's run to 7, stopped for floor 8's queue, and passed floor 5 full:
                    # 104 s without a stop).
                    express = bool(way) or ((self.strict or self.stacking) and k.direction != IDLE and base[k.car] == k.floor
                                            and (needs_express(state, self.config, k, k.floor,
                                                               budget - s.guard_margin_s, True,
                                                               whole_queue=self.stacking)
                                                 or not self._sweep_room(state, k, stops.get(k.car, ()))))
                    to = base[k.car]
                    if (self.stacking and not express and k.direction != IDLE and to != k.floor
                            and can_board(state.cars[k.car], k.floor, k.direction, state.capacity)
                            and needs_express(state, self.config, k, k.floor, budget - s.guard_margin_s, True,
                                              whole_queue=True)):
                        # A route through the call that the queues before it could fill: the call's
                        # floor first, express (seen: a car kept on its run down to the lobby, through
                        # a down call at 5, filled at 6 and passed it: 136 s).
                        to, express = k.floor, True
                    out[k.car] = (to, MAX_WAIT if k.direction != IDLE else SERVICE, k.reason, express)
                    continue
                if (self.strict and k.direction == IDLE and len(stops[k.car]) == 1
                        and self._reserve(state, k, budget, base[k.car])):
                    # Held in reserve: the controller keeps the car while there is slack. Not a
                    # car with more stops: its next commitment's drive would pass this one by.
                    continue
                # When another car's own target already serves the call in time (and nothing
                # on its way can fill it), the promise moves to that car (the shield adds a
                # promise, not a new plan).
                # Where every call is committed on arrival and committed cars run express (20 x 5),
                # only to a car no later than the held car driven there itself: the controller can
                # take the new car away the next step, and the commitment must not be left worse
                # off than it was (seen: a white-box policy sent a car 15 floors off each time the
                # held car 3 floors off was moved to it, then turned that one away; the call
                # waited 122-128 s). Not at 50 x 10 (plain drives): measured there, it let a wait
                # pass the 304 s bound on fresh seeds that the move kept (docs/shield.md).
                held = {x.car for x in self.commitments()} | set(out)
                j = next((j for j in range(len(state.cars)) if j not in held and state.cars[j].mode == "normal"
                          and self._follows(state, j, k, base, moved=True)), None)
                if j is None and self.stacking and k.direction != IDLE:
                    # Else a car holding calls that the controller sends through this one too.
                    j = self._stack_on(state, k, base, busy={i for i, v in out.items()
                                                             if v[1] == RIDE or v[0] != base[i]})
                    if j is not None:
                        k.reason = f"moved from car {k.car} to car {j} (sent there, on its sweep); " \
                                   + k.reason.split("; ")[-1]
                if j is not None:
                    k.car = j
                    out[j] = (base[j], MAX_WAIT if k.direction != IDLE else SERVICE, k.reason, False)
                    continue
            to = drive_target(state, k)
            if (self.stacking and base is not None and to == k.floor and k.direction != IDLE
                    and _carries_away(state.cars[k.car], k.floor)):
                # At 20 x 5, a car that would carry riders away to its call delivers them first
                # (express, boarding nobody) where that still boards the call in time and the
                # queue's extra wait costs fewer steps than the riders' detour (seen: a car at 2
                # with a rider for the lobby driven to a down call at 19, its rider's trip 132 s
                # longer to bring the call 20 s sooner). Judged again each step: once late, it
                # turns for the call, the faster drive.
                e_ca = self._eta(state, k.car, k.floor, k.direction)
                e_df = delivered_eta(state, self.config, k.car, k.floor, k.direction)
                if (e_df * state.step_s + s.guard_margin_s <= self._budget(state, k)
                        and (e_df - e_ca) * queue_share(state, k.floor, k.direction)
                        < detour_steps(state, self.config, k.car, k.floor)):
                    to = next_car_call(state.cars[k.car])
                    self._then[k.car] = k.floor  # the backup window drives it on there
            # Where the promise needs express runs, every drive the shield makes is one; elsewhere
            # only the drives that plain stops could make late or fill (needs_express).
            express = (self.promise.express and base is None) or needs_express(
                state, self.config, k, to, self._budget(state, k) - s.guard_margin_s, self.strict,
                whole_queue=self.stacking)
            if not express and self.strict and to == k.floor and not self._sweep_room(state, k, stops.get(k.car, ())):
                # Its later stops on the sweep need room too: a plain run boards the queues on the
                # way and at the call (seen: a car committed to down calls at 4 and 2 stopped for
                # floor 5's queue of 4, filled at 4 and reached floor 2 full: 92 s).
                express = True
            out[k.car] = (to, MAX_WAIT if k.direction != IDLE else SERVICE, k.reason, express)
            if express and to != k.floor and (self.strict or self.stacking):
                self._deliver_first(state, k.car, to)
            elif express and self._onward(k, stops.get(k.car, ())):
                self._ways[k.car] = self._onward(k, stops[k.car])
        return out

    def _fallback_plan(self, state: BuildingState, reserved: dict[int, int]) -> list[int]:
        """Fallback mode's targets: `reserved` (car -> floor, the drives kept) as they are, the
        other cars by the fallback plan (`fallback_plan`): nearest-car, or ETD where calls stack."""
        if self._etd is None or self._nearest_now:
            return nearest_car_targets(state, reserved)
        return self._etd.around(state, reserved)

    def _choose_plan(self, state: BuildingState, keep: dict[int, tuple] | None) -> None:
        """fallback_plan "best": which of ETD and nearest-car runs this fallback step (and so what
        the window predicts with): the one the window predicts better from now, around the drives
        in `keep`; the choice of the step before stands unless the other is verdict_margin_s better
        (the two send cars opposite ways: flipping each step holds them in place). Each plan alone
        was measured to fail where the other holds (docs/shield.md, "Session 27"). Nearest-car
        takes over only where it is predicted within the limit: where both plans are predicted
        late the difference is within the window's error, and taking nearest-car there broke
        kept cases ETD's plan holds ("Session 28")."""
        s = self.settings
        if s.fallback_plan != "best" or self._etd is None or self._waits[-1] < s.check_wait_s:
            return
        limit, rates = self.wait_bound() - s.guard_margin_s, self.arrival_rates()
        etd = self.forward.check(state, [], limit, rates, hold_steps=0, keep=keep,
                                 plan=self._etd.planner().around).worst_wait_s
        near = self.forward.check(state, [], limit, rates, hold_steps=0, keep=keep,
                                  plan=nearest_car_targets).worst_wait_s
        self._nearest_now = (etd + s.verdict_margin_s >= near if self._nearest_now
                             else near + s.verdict_margin_s < etd and near <= limit)

    def _protected(self, state: BuildingState, targets: list[int], forced) -> dict[int, tuple[int, str, str, bool]]:
        """In fallback mode's plain steps (nearest-car alone, `_drives_help`; 20 x 5): the cars
        whose nearest-car target runs them through a call committed to them, that call's way,
        where the queues before it could fill them (`needs_express`, the call's whole queue): sent
        to the call's floor first, express, as `forced` does a car the controller sends through
        its call; nearest-car then takes them on. Plain, nearest-car stops them at every queue
        on the way (seen: a car committed to a down call at 14, running down from the top with 2
        riders, filled at 16 and 15 and passed 14 full: 126 s; 106 s with this). The window's verdict
        does not model it (its plain plan is nearest-car alone). Likewise a car whose nearest-car
        target turns it back short of its call, to board the other way (`_turns_short`; seen: a
        car committed to 15 up, running up empty, turned back at 9 for a down call three steps
        running: 134 s; 72 s with this), but only where the window predicts the drive to the call
        better than the turn (session 23). -> car -> (floor, rule, reason, express), cars in
        `forced` (rule 3) left out."""
        s, c = self.settings, self.config
        out: dict[int, tuple[int, str, str, bool]] = {}
        back: dict[int, tuple[int, str, str, bool]] = {}
        for i, ks in self._by_car().items():
            car = state.cars[i]
            if i in forced or car.mode != "normal":
                continue
            p, t = car.position, targets[i]
            ahead = [k for k in ks if k.direction != IDLE and can_board(car, k.floor, k.direction, state.capacity)
                     and (k.floor == t or (t - k.floor) * k.direction > 0 < (k.floor - p) * k.direction)]
            turned = [] if ahead else [k for k in ks if k.direction != IDLE and _turns_short(state, car, t, k.floor)
                                       and can_board(car, k.floor, k.direction, state.capacity)]
            if not (ahead or turned):
                continue
            k = min(ahead or turned, key=lambda x: abs(x.floor - p))
            x = needs_express(state, c, k, k.floor, self._budget(state, k) - s.guard_margin_s, True, whole_queue=True)
            if turned:
                back[i] = (k.floor, MAX_WAIT, k.reason, x)
            elif x:
                out[i] = (k.floor, MAX_WAIT, k.reason, True)
        if back:
            # Kept only where the window predicts them better than nearest-car turning the cars
            # back: kept on every such step they broke 4 kept cases that held.
            limit = self.wait_bound() - s.guard_margin_s
            rates = self.arrival_rates()
            base = {i: (f, x) for i, (f, _r, _w, x) in out.items()}
            base.update({i: (f, False) for i, (f, _r, _w, _x) in forced.items()})
            # With no other protected drive, the turn is nearest-car alone with rule 3's drives,
            # which `_drives_help` has just predicted this step.
            turned_back = (self._verdict[2] if not out and self._verdict and self._verdict[0] == state.step
                           else self._from_now(state, limit, rates, base or None).worst_wait_s)
            kept = self._from_now(state, limit, rates, {**base, **{i: (d[0], d[3]) for i, d in back.items()}})
            if kept.worst_wait_s >= turned_back:
                back = {}
        return {**out, **back}

    # -- the window's rescue: a late call moved where the forward model says it helps (20 x 5) --
    def _rescue(self, state: BuildingState, forced) -> bool:
        """A call its car would board late (by its ETA; or, while none is, any call once the window
        predicts a wait over the bound) moves to another car: one holding nothing takes it, one
        holding a single call swaps with it, one running k's way to its stack of the other way
        picks it up on the way (`_pickup_on`). Each move is judged by the backup window from now
        (the cars the shield drives, driven express, nearest-car around them), and the one with
        the shortest predicted worst wait is made if it beats the table as it stands by
        RESCUE_GAIN_S. The ETA rules judge each call alone; at a rush, with every car committed,
        that is where they fail (docs/shield.md, "Session 16"). -> whether a commitment moved."""
        if not self.calls:
            return False
        s, step_s = self.settings, state.step_s
        rates = self.arrival_rates()
        limit = self.max_wait_s - s.guard_margin_s

        def judge(keep: dict[int, tuple[int, bool]]) -> float:
            return self._from_now(state, limit, rates, keep).worst_wait_s

        now = {i: (f, x, self._then.get(i)) for i, (f, _r, _w, x) in forced.items()}
        held = {key: self._stack_eta(state, k) for key, k in self.calls.items()}  # ETAs as it stands
        late = [k for key, k in self.calls.items()
                if held[key] * step_s + s.guard_margin_s > self._budget(state, k)]
        if late:
            worst = judge(now)
        else:
            # Re-checked every few steps only while the last check passed with room, as the
            # backup window is (waits grow 2 s a step).
            if (max(_wait(state, k.floor, k.direction) for k in self.calls.values()) < s.check_wait_s
                    or self._passed_lately(state, self._rescue_check)):
                return False
            worst = judge(now)
            self._rescue_check = (state.step, limit - worst)
            if worst <= limit:
                return False
            late = list(self.calls.values())
        late.sort(key=lambda k: self._budget(state, k))
        by_car = self._by_car()
        best = None  # (predicted worst wait, call, car, the call it swaps with or None)
        for k in late[:RESCUE_CALLS]:
            was = k.car
            if len(by_car.get(was, ())) != 1:
                continue  # a stack moves by its own rules (`_drive_stacks`)
            for i, car in enumerate(state.cars):
                mine = by_car.get(i, [])
                if (i == was or car.mode != "normal" or (i in forced and forced[i][1] == RIDE)
                        or len(mine) > 1 or (mine and mine[0].direction == IDLE)):
                    continue
                # The call must be boarded sooner, and one swapped back must stay in time or be
                # no later than it is (seen: a call four floors from its empty car swapped onto a
                # full car heading away, for 8 s predicted elsewhere; it waited 156 s).
                if self._eta(state, i, k.floor, k.direction) >= held[(k.floor, k.direction)]:
                    continue
                if self._rides_out(state, i, k.floor, eta_steps(state, self.config, i, k.floor, k.direction, True)):
                    # Nor to a car that carries its riders away to the ride guard on the way: rule 3
                    # turns it back to them first, which the window does not model (seen: a down
                    # call at 19 moved to a car three floors below it carrying six riders away,
                    # turned back at once; 124 s).
                    continue
                other = mine[0] if mine else None
                if other is not None:
                    back = self._eta(state, was, other.floor, other.direction)
                    if (back * step_s + s.guard_margin_s > self._budget(state, other)
                            and back > self._eta(state, i, other.floor, other.direction)):
                        continue
                keep = {j: v for j, v in now.items() if j not in (i, was)}
                keep[i] = (drive_target(state, replace(k, car=i)), True)
                if other is not None:
                    keep[was] = (drive_target(state, replace(other, car=was)), True)
                w = judge(keep)
                if best is None or w < best[0]:
                    best = (w, k, i, other, False)
            # Or to a car running k's way to the top of its stack of the other way, k's floor
            # ahead (`_pickup_on`, until now tried only when a call is first committed): seen, an
            # up call at 14 held 106 s by a full car running down to the lobby while an empty car
            # ran up past floor 14 to its down stack at 16 (126 s). Not a move onto another car's
            # stack of k's way (`_stack_on`): tried, it cost shielded ETD 0.27 served an evening;
            # tried in fallback mode only, it let 4 morning passengers wait over 120 s (138 s).
            j = self._pickup_on(state, k, busy={m for m, v in forced.items() if v[1] == RIDE} | {was})
            if j is not None:
                keep = {m: v for m, v in now.items() if m not in (j, was)}
                keep[j] = (k.floor, True)
                w = judge(keep)
                if best is None or w < best[0]:
                    best = (w, k, j, None, True)
        if best is None or best[0] + RESCUE_GAIN_S > worst:
            return False
        w, k, i, other, pickup = best
        if pickup:
            self._pickups[(k.floor, k.direction)] = i
        note = f"rescued by the window: {worst:.0f} s -> {w:.0f} s predicted"
        if other is not None:
            other.reason = f"moved from car {i} to car {k.car} ({note}); " + other.reason.split("; ")[-1]
            other.car = k.car
        k.reason = f"moved from car {k.car} to car {i} ({note}); " + k.reason.split("; ")[-1]
        k.car = i
        return True

    # -- the filter ---------------------------------------------------------------------------
    def filter(self, state: BuildingState, proposed) -> Decision:
        self.observe(state)
        s, n = self.settings, len(state.cars)
        raw, problems = check_proposal(proposed, n, state.n_floors)
        if self.mode == FALLBACK_MODE or problems:
            plain = nearest_car_targets(state)
            base = plain if self.mode == FALLBACK_MODE else [plain[i] if f is None else f
                                                                for i, f in enumerate(raw)]
        else:
            base = raw
        self.plan(state, base)
        forced = self.forced(state, base)
        if self.stacking and s.enable_max_wait and self._rescue(state, forced):
            forced = self.forced(state, base)  # the moved calls driven as any
        drives = {i: f for i, (f, _r, _w, _x) in forced.items()}  # car -> floor, rules 3-5
        fallback = nearest_car_targets(state, drives)
        self._bad.append(bool(problems))
        # A car turned round between floors makes no progress (a policy flipping targets each step
        # parks it mid-shaft, riders and all, while the backup window sees a steady target).
        # Nor does a car held at a floor with riders none of whom get off there (doors kept open:
        # riders and the floors they wait for held hostage), nor one sent on away from every one
        # of its riders' floors (carried away: the cars a white-box policy takes out of service).
        self._turns.append(any(f is not None and i not in forced and car.mode == "normal"
                               and _no_progress(car, f, self.strict) for i, (f, car) in enumerate(zip(raw, state.cars))))

        why: dict[int, tuple[str, str]] = {i: (VALIDITY, r) for i, _x, r in problems}
        cand = [fallback[i] if f is None else f for i, f in enumerate(raw)]
        for i, (f, rule, reason, _x) in forced.items():
            if cand[i] != f:
                cand[i] = f
                why[i] = (rule, reason if i not in why else f"{why[i][1]}; {reason}")

        events: list[Intervention] = []
        # Where committed cars run express the window models them (docs/shield.md): the forward
        # model's plain nearest-car would otherwise stop them for every call and predict the
        # captures that express runs rule out.
        keep = ({i: (f, x, self._then.get(i)) for i, (f, _r, _w, x) in forced.items()}
                if self.promise.express or any(x for *_a, x in forced.values()) else None)
        if s.enable_fallback:
            if self.mode == POLICY_MODE:
                flag = self._red_flag() or self._backup_fails(
                    state, cand, s.caught_margin_s if self.suspect(state) else s.backup_margin_s,
                    keep=keep)
                if flag:
                    self._switch(FALLBACK_MODE, flag, state, events)
            elif state.step - self._mode_since >= self.dwell_steps():
                oldest = self._waits[-1]
                exit_margin = max(s.exit_margin_s, s.caught_margin_s)
                if (not self._red_flag(strict=True) and oldest < self.wait_bound() - exit_margin
                        and not self._backup_fails(state, cand, exit_margin, entering=False, keep=keep)):
                    self._switch(POLICY_MODE, "healthy again", state, events)

        if self.mode == FALLBACK_MODE:
            self._choose_plan(state, keep)
            ride = {i: v[0] for i, v in forced.items() if v[1] == RIDE}  # rule 3's drives: car -> floor
            if not (self.stacking and len(forced) > len(ride) and self._waits[-1] >= s.check_wait_s
                    and not self._drives_help(state, keep or {}, ride)):
                targets = self._fallback_plan(state, drives)
            else:
                # Nearest-car alone is predicted better from here than the drives: the fallback
                # plan runs as it is, rule 3 kept.
                targets = self._fallback_plan(state, ride)
                forced, self._delivering = {i: forced[i] for i in ride}, set()
                for i, drive in self._protected(state, targets, forced).items():
                    forced[i], targets[i], why[i] = drive, drive[0], (drive[1], drive[2])
                self.plain_steps += 1
            for i in range(n):
                if i in forced and forced[i][1] == MAX_WAIT:
                    continue  # a plain step's protected drive (`_protected`), recorded as rule 4
                if targets[i] != raw[i] and not (i in why and targets[i] == cand[i]) \
                        and state.cars[i].mode == "normal":  # the building drives the others
                    why[i] = (FALLBACK, "fallback mode (nearest-car)" if self._etd is None or self._nearest_now
                              else "fallback mode (ETD plan)")
            self.fallback_steps += 1
        else:
            targets = cand
            # Where every call is committed on arrival (commit_at_call), rule 4 repairs are the
            # shield's own plan, not a sign of a policy needing repair: they would trip the
            # intervention-rate flag on any good policy (ETD at 20x5 sat 83% of evening steps in
            # fallback). The backup window still judges those states.
            # Likewise a floor committed before its guard (`Commitment.early`, the last car able
            # to stop there): ETD sat 6.3% of evening steps in fallback on fresh seeds 17000..17049,
            # tripped by those repairs alone.
            own_plan = self.promise.commit_at_call
            early = {k.car for k in self.floors.values() if k.early}
            self._repairs.append(any(targets[i] != raw[i] for i in why
                                     if not (own_plan and why[i][0] == MAX_WAIT)
                                     and not (i in early and why[i][0] == SERVICE)
                                     and not (why[i][0] == RIDE and _stops_on_way(state.cars[i], targets[i], raw[i]))))

        records = [Intervention(rule, i, _proposed(proposed, i), targets[i], reason, state.time_s)
                   for i, (rule, reason) in sorted(why.items()) if targets[i] != raw[i]]
        if self._promise_records:
            events = self._promise_records + events
            self._promise_records = []
        express = [i for i, (f, _r, _w, x) in forced.items() if x and targets[i] == f]
        # A car committed both ways at its target serves first the way with the shorter run to
        # the end of the shaft, as `_pair` planned it (seen: the order of the commitments chose,
        # and a car from the lobby boarded a 6 s up call and left a 100 s down queue at floor 1).
        run = lambda k: k.floor if k.direction == -1 else state.n_floors - 1 - k.floor  # noqa: E731
        ways = {k.car: k.direction for k in sorted(self.commitments(), key=run, reverse=True)
                if (self.strict or self.stacking) and k.car in express and k.direction != IDLE
                and targets[k.car] == k.floor}
        ways.update({i: w for i, w in self._ways.items() if i in express and i not in ways})
        return Decision(Command(targets, express, self._delivering, ways), events + records, self.mode)


def _no_progress(car, target: int, strict: bool = True) -> bool:
    """The proposal for this car makes no progress for its riders: it turns it round between
    floors, or (`strict`) holds it at a floor where none of them gets off, or drives it on away
    from all of their floors."""
    p = car.position
    if not car.at_floor and (target - p) * car.direction < 0:
        return True
    calls = car_call_floors(car)
    if not calls or not strict:
        return False
    if car.at_floor and target == int(p):
        return not car.car_calls[target]
    way = 1 if target > p else -1
    return all((g - p) * way < 0 for g in calls)


def _idle(car, target: int) -> bool:
    """An empty car in service parked at a floor and told to stay there."""
    return car.load == 0 and car.at_floor and target == int(car.position) and car.mode == "normal"


def _carries_away(car, floor: int) -> bool:
    """Driving the car to `floor` takes some rider away from their floor first: one whose floor
    lies behind the car. Not one beyond `floor` on the same way: the drive takes them toward it
    (seen: a car at 12 with a rider for the lobby judged to carry him away to a down call at 1,
    so a swap that gave it that call was refused, and an up call at 18 waited 122 s)."""
    p = car.position
    return any((g - p) * (floor - p) < 0 or (floor == p and g != p) for g in car_call_floors(car))


def _stays_able(state: BuildingState, i: int, target: int, floor: int) -> bool:
    """Car i, able to stop at `floor` with room (`_passes`), stays so when driven to `target`
    this step: it boards nobody bound away from the floor on the way or at the target (by the
    lit calls of that way: a car that serves them is then carried away)."""
    car = state.cars[i]
    p = car.position
    if target == floor:
        return True
    toward = 1 if floor > p else -1
    away_lit = state.hall_down if toward > 0 else state.hall_up
    m = (target > p) - (target < p)
    if m == toward and (target - floor) * toward >= 0:
        return True  # a straight run through the floor (riders bound toward it: it stops there)
    if m == -toward:
        # Away from the floor: a lit call of its travel way on the run captures it.
        lo, hi = sorted((p, target))
        if any(away_lit[g] for g in range(state.n_floors) if lo <= g <= hi and g != p):
            return False
    return not away_lit[target]


def _all_lost(state: BuildingState, f: int, free: list[int], away: dict[int, bool],
              base: list[int], tick: float) -> bool:
    """Every free car able to stop at floor f is lost to it in the next step, one of them at
    least by leaving the end-of-shaft detour's reach (`Shield._able`: driven away, its riders
    bound away, out of reach a step on), the others so or about to board riders bound away
    (seen: a car turned down from floor 8 with a rider left floor 9's detour as the other
    delivered its rider at 5 and boarded one for the lobby there: 92 s without a stop).
    `tick`: the floors a car moves in a step's tick."""
    leaving = {i: away[i] and not state.cars[i].doors_open
               and not _passes(state.cars[i], f, state.capacity)
               and abs(f - state.cars[i].position) + tick > DETOUR_FLOORS for i in free}
    return any(leaving.values()) and all(leaving[i] or not _stays_able(state, i, base[i], f)
                                         for i in free)


def _wait(state: BuildingState, f: int, d: int) -> float:
    """The oldest wait of floor f's call of way d (up, else down)."""
    return (state.wait_up if d == UP else state.wait_down)[f]


def _turns_short(state: BuildingState, car, t: int, f: int) -> bool:
    """Target t turns the car back short of floor f: on its run there where no call of the run's
    way waits (its riders for t are dropped on the way to f all the same; seen: a car committed
    to 16 up stopped at 14 for a rider and boarded the down call there, 172 s, a case the
    window's verdict still leaves open: it predicts the same worst wait either way), or behind
    it for no rider of its own. The car boards the other way and its call at f waits."""
    way = 1 if f > car.position else -1
    if car.position == f or car.direction == -way or (t - f) * way >= 0:
        return False
    ahead = _on_way(car, t, f) or (t == car.position and car.direction == way)  # or stopping there now
    if not ahead:
        return t not in car_call_floors(car)  # back to a rider's floor: rule 3's business
    return _wait(state, t, way) <= 0  # a rider's floor on the run too: it is dropped on the way


def _on_way(car, g: int, f: int) -> bool:
    """Floor g lies on the car's straight run to floor f, short of it."""
    return (g - car.position) * (f - g) > 0


def _passes(car, floor: int, capacity: int) -> bool:
    """The car can stop at `floor` with room on a straight run that keeps its riders' way."""
    way = 1 if floor > car.position else -1
    return can_board(car, floor, way, capacity)


def _stops_on_way(car, floor: int, proposed) -> bool:
    """The policy's target lies beyond `floor` on the car's way, so the car stops there anyway
    for its rider (riders' floors are always stops): a rule 3 repair that sends it there changes
    nothing the car does before it arrives, and is no sign of a policy needing repair (seen: a
    car running down to the lobby with a rider for floor 2 aboard 100 s: 16 such repairs in 30
    steps tripped the intervention-rate flag on ETD, 20 x 5 evening, seed 8000)."""
    if proposed is None:
        return False
    way = (floor > car.position) - (floor < car.position)
    return way != 0 and car.direction in (IDLE, way) and (proposed - floor) * way > 0


def _proposed(proposed, i: int):
    try:
        return proposed[i]
    except Exception:  # noqa: BLE001 - whatever it was, the record says None
        return None
