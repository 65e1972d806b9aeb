"""Shared by the shield tests: drive the real simulator through the shield and check S1-S5 at
every tick (the ledger is read here, in the test, never by the shield)."""

from __future__ import annotations

from liftshield.shield import ShieldConfig, ShieldedDispatcher
from liftshield.shield.commitments import car_call_floors
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig, make_config
from liftshield.sim.state import IDLE

# The load envelope of docs/shield.md: per pattern, the highest rate (passengers per 2 s step)
# at which the 120 s promise was confirmed on the default building.
ENVELOPE = {"morning_rush": 0.45, "evening_rush": 0.45, "lunch_time": 0.30, "quiet": 0.24}


def envelope_config(pattern: str) -> BuildingConfig:
    base = BuildingConfig()
    return make_config({**base.model_dump(),
                        "traffic": {**base.traffic.model_dump(), pattern: ENVELOPE[pattern]}})


class Scripted:
    """A policy replaying a fixed list of target lists (hypothesis draws the list)."""

    def __init__(self, script: list[list[int]]):
        self.script = script
        self.t = 0

    def reset(self, seed: int = 0) -> None:
        self.t = 0

    def decide(self, state):
        out = self.script[self.t % len(self.script)]
        self.t += 1
        return [f % state.n_floors for f in out[: len(state.cars)]] + [0] * (len(state.cars) - len(out))


class Drive:
    """One building, one shielded policy; `advance(ticks)` steps and checks every invariant."""

    def __init__(self, config: BuildingConfig, pattern: str, seed: int, policy,
                 shield_config: ShieldConfig | None = None):
        self.config = config
        self.building = Building(config, pattern)
        self.state = self.building.reset(seed)
        self.shielded = ShieldedDispatcher(policy, config, shield_config)
        self.shielded.reset(seed)
        self.shield = self.shielded.shield
        self.committed: dict[tuple[int, int], tuple[int, int]] = {}  # call -> (oldest arrival, car)

    def advance(self, ticks: int) -> None:
        for _ in range(ticks):
            if self.building.done:
                return
            self.tick()

    def tick(self) -> None:
        b, state = self.building, self.state
        targets = self.shielded.decide(state)
        # S1: valid output whatever the policy said.
        assert len(targets) == len(state.cars), f"S1: {len(targets)} targets for {len(state.cars)} cars"
        assert all(type(t) is int and 0 <= t < state.n_floors for t in targets), f"S1: invalid {targets}"
        self._check_commitments(state, targets)
        b.step(targets)
        self.state = b.state()
        self._check_ledger()

    def _check_commitments(self, state, targets) -> None:
        """S3: a call past the guard for a full step has a committed car heading its way, and
        the commitment holds until the call is served."""
        s = self.shield
        if not s.settings.enable_max_wait:
            return
        calls = {(k.floor, k.direction): k for k in s.calls.values()}
        for f, d, w in state.hall_calls():
            if w < s.guard_s + state.step_s:
                continue
            k = calls.get((f, d))
            if k is None:
                # One commitment per car: more calls past the guard than cars wait for a free one.
                busy = {c.car for c in s.commitments()}
                assert len(busy) == len(state.cars), \
                    f"S3: call {f} {d:+d} waited {w:.0f} s (guard {s.guard_s:.0f} s), a car is free, none committed"
                continue
            car, t = state.cars[k.car], targets[k.car]
            heading = (t == f or t in car_call_floors(car)
                       or (t - car.position) * (f - car.position) > 0 or car.position == f)
            assert heading, f"S3: car {k.car} committed to floor {f} is sent to {t} from {car.position}"
        for key, (arrival, _car) in list(self.committed.items()):
            f, d = key
            lit = (state.hall_up if d > 0 else state.hall_down)[f]
            wait = (state.wait_up if d > 0 else state.wait_down)[f]
            same = lit and state.step - round(wait / state.step_s) == arrival
            if same:
                assert key in calls, f"S3: commitment to call {f} {d:+d} dropped before it was served"
            else:
                del self.committed[key]
        for key, k in calls.items():
            if k.direction != IDLE:
                self.committed.setdefault(key, (k.arrival_step, k.car))

    def _check_ledger(self) -> None:
        b, c = self.building, self.config
        now, step_s = b.t, c.step_s
        limit = self.shield.settings.max_wait_s
        # S2: nobody waits over the limit (waiting now, or at boarding).
        for floor in b.queues:
            for q in floor.values():
                if q:
                    w = (now - q[0].arrival) * step_s
                    assert w <= limit, f"S2: passenger at floor {q[0].origin} has waited {w:.0f} s"
        ride_bound = self.shield.ride_bound_s
        for car in b.cars:
            # S5: capacity holds.
            assert len(car.riders) <= c.capacity, f"S5: {len(car.riders)} riders over capacity {c.capacity}"
            for p in car.riders:
                # S2: riders are delivered within the stated ride bound.
                assert (p.board - p.arrival) * step_s <= limit, f"S2: boarded after {(p.board - p.arrival) * step_s:.0f} s"
                ride = (now - p.board) * step_s
                assert ride <= ride_bound, f"S2: rider aboard for {ride:.0f} s (bound {ride_bound:.0f} s)"
        # S5: passengers are conserved.
        n = b.counts()
        assert n["spawned"] == n["waiting"] + n["riding"] + n["delivered"], f"S5: ledger {n}"
