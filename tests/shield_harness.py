"""Shared by the shield tests: drive the real simulator through the shield and check the promise
from the passenger ledger (the Building's records: arrival, boarding, alighting; its cars' doors,
loads and applied targets), never from the shield's own tables or thresholds.

Per tick (the moment matters): S1 (valid output), S3 (a call past the guard has a car heading its
way), capacity. Whenever asked (`check_*`, the state machine's invariants): S2 (no wait over the
limit, so far, read from the ledger), G4 (no ride over the bound), G3 (no floor's service gap
over the interval, tracked per tick from the cars), S5 (passengers conserved)."""

from __future__ import annotations

from liftshield.shield import ShieldConfig, ShieldedDispatcher
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig, make_config
from liftshield.sim.evaluate import MAX_DRAIN_S, drain_building

# The load envelope of docs/shield.md: per pattern, the highest rate (passengers per 2 s step)
# at which the 120 s promise was confirmed on the default building.
ENVELOPE = {"morning_rush": 0.45, "evening_rush": 0.45, "lunch_time": 0.30, "quiet": 0.24}


def envelope_config(pattern: str, base: BuildingConfig | None = None) -> BuildingConfig:
    base = base or BuildingConfig()
    return make_config({**base.model_dump(),
                        "traffic": {**base.traffic.model_dump(), pattern: ENVELOPE[pattern]}})


def drive_bound_s(config: BuildingConfig) -> float:
    """The worst drive to any floor, as docs/shield.md states it, computed here from the building
    alone (not the shield's code): the full shaft, a stop with dwell at every floor between, its
    own dwell and the step in which the shield sees it."""
    c = config
    steps = (c.n_floors - 1) * c.ticks_per_floor + max(0, c.n_floors - 2) * c.dwell_steps + c.dwell_steps + 1
    return steps * c.step_s


def guard_s(config: BuildingConfig, s: ShieldConfig) -> float:
    """The age at which docs/shield.md promises a call a car heading its way (rule 2's guard)."""
    return max(0.0, s.max_wait_s - drive_bound_s(config) - s.guard_margin_s)


def ride_bound(config: BuildingConfig, s: ShieldConfig) -> float:
    return s.ride_guard_s + 2 * drive_bound_s(config)


def promised(shield, name: str) -> float:
    """What the shield promises for its building: its per-building promise where it states one
    (`shield.promise.max_wait_s` / `.service_interval_s`, issue 9 item 3), else the setting."""
    return float(getattr(getattr(shield, "promise", None), name, getattr(shield.settings, name)))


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
    """One building, one shielded policy; `advance(ticks)` steps, checking the per-tick rules."""

    def __init__(self, config: BuildingConfig, pattern: str, seed: int, policy,
                 shield_config: ShieldConfig | None = None, building: Building | None = None):
        self.config = config
        self.settings = shield_config or ShieldConfig()
        self.building = building or Building(config, pattern)
        self.state = self.building.reset(seed)
        self.shielded = ShieldedDispatcher(policy, config, shield_config)
        self.shielded.reset(seed)
        self.shield = self.shielded.shield
        self.max_wait_s = promised(self.shield, "max_wait_s")
        self.service_interval_s = promised(self.shield, "service_interval_s")
        self.guard_s = guard_s(config, self.settings)
        self.last_service = [-10**9] * config.n_floors
        self.max_gap_s = 0.0
        self.where_gap = ""

    def advance(self, ticks: int) -> None:
        for _ in range(ticks):
            if self.building.done:
                return
            self.tick()

    def drain(self, limit_s: float = MAX_DRAIN_S) -> None:
        """Past the episode's end, sim.evaluate's drain (no new arrivals, until every passenger
        has alighted, at most limit_s), with the per-tick checks, so the ledger checks see whole
        waits and rides, uncensored."""
        started = False

        def decide(state):
            nonlocal started
            if started:
                self._after()
            started = True
            self.state = state
            return self._decide(state)

        drain_building(self.building, decide, limit_s)
        if started:
            self._after()
            self.state = self.building.state()

    def run(self) -> "Drive":
        """The whole episode and its drain, then every ledger check."""
        self.advance(self.config.episode_steps)
        self.drain()
        self.check_all()
        return self

    def tick(self) -> None:
        self.building.step(self._decide(self.state))
        self._after()
        self.state = self.building.state()

    def _decide(self, state) -> list[int]:
        targets = self.shielded.decide(state)
        # S1: valid output whatever the policy said.
        assert len(targets) == len(state.cars), f"S1: {len(targets)} targets for {len(state.cars)} cars"
        assert all(type(t) is int and 0 <= t < state.n_floors for t in targets), f"S1: invalid {targets}"
        self._check_heading(targets)
        self._before = [len(car.riders) for car in self.building.cars]
        return targets

    def _after(self) -> None:
        """After a step: capacity, and the service gaps (G3) from the cars' doors and loads."""
        b, c = self.building, self.config
        tpf = c.ticks_per_floor
        for car, n0 in zip(b.cars, self._before):
            # S5: capacity holds at every moment.
            assert len(car.riders) <= c.capacity, f"S5: {len(car.riders)} riders over capacity {c.capacity}"
            if car.tick % tpf == 0 and (car.doors or car.dwell > 0) and min(n0, len(car.riders)) < c.capacity:
                self.last_service[car.tick // tpf] = b.t
        for f, floor in enumerate(b.queues):
            heads = [q[0].arrival for q in floor.values() if q]
            if heads:
                gap = (b.t - max(self.last_service[f], min(heads))) * c.step_s
                if gap > self.max_gap_s:
                    self.max_gap_s, self.where_gap = gap, f"floor {f} at {b.t * c.step_s:.0f} s"

    def _check_heading(self, targets: list[int]) -> None:
        """S3, from the building: before the step, a call whose oldest passenger has waited a full
        step past the guard has a car heading its way under the targets applied now (at the floor,
        sent to it or beyond it, or to a rider's floor first), unless at least one such call per
        car is older (one car per call: the later ones wait for a car to free up)."""
        b, c = self.building, self.config
        if not self.settings.enable_max_wait:
            return
        now, step_s, tpf = b.t, c.step_s, c.ticks_per_floor
        late = sorted((q[0].arrival, f) for f, floor in enumerate(b.queues) for q in floor.values()
                      if q and (now - q[0].arrival) * step_s >= self.guard_s + step_s)
        for arrival, f in late[: len(b.cars)]:
            heading = any(pos == f or t == f or t in {p.dest for p in car.riders} or (t - pos) * (f - pos) > 0
                          for car, t in zip(b.cars, targets) for pos in [car.tick / tpf])
            assert heading, (f"S3: the call at floor {f} has waited {(now - arrival) * step_s:.0f} s "
                             f"(guard {self.guard_s:.0f} s) and no car is heading its way")

    # -- ledger checks (any time: the ledger keeps the whole history) -----------------------
    def check_wait(self) -> None:
        """S2: nobody has waited over the limit so far (boarded, or still waiting)."""
        b, limit = self.building, self.max_wait_s
        for p in b.passengers:
            w = ((p.board if p.board >= 0 else b.t) - p.arrival) * self.config.step_s
            assert w <= limit, f"S2: passenger {p.pid} at floor {p.origin} waited {w:.0f} s (limit {limit:.0f} s)"

    def check_ride(self) -> None:
        """G4: nobody has been aboard over the stated ride bound so far."""
        b, bound = self.building, ride_bound(self.config, self.settings)
        for p in b.passengers:
            if p.board >= 0:
                r = ((p.alight if p.alight >= 0 else b.t) - p.board) * self.config.step_s
                assert r <= bound, f"G4: passenger {p.pid} aboard for {r:.0f} s (bound {bound:.0f} s)"

    def check_service(self) -> None:
        """G3: no floor has had waiting demand for longer than the interval without a stop with room."""
        limit = self.service_interval_s
        assert self.max_gap_s <= limit, f"G3: {self.where_gap} had no stop with room for {self.max_gap_s:.0f} s"

    def check_conservation(self) -> None:
        """S5: every passenger is in exactly one place: waiting (not boarded), riding (boarded, not
        alighted), or delivered."""
        b = self.building
        waiting = [p for floor in b.queues for q in floor.values() for p in q]
        riding = [p for car in b.cars for p in car.riders]
        delivered = [p for p in b.passengers if p.alight >= 0]
        assert all(p.board < 0 for p in waiting) and all(p.board >= 0 > p.alight for p in riding), \
            "S5: a passenger's ledger disagrees with where they are"
        ids = [p.pid for p in waiting + riding + delivered]
        assert len(ids) == len(set(ids)) == len(b.passengers), \
            f"S5: {len(b.passengers)} spawned, {len(waiting)} waiting + {len(riding)} riding + {len(delivered)} delivered"

    def check_all(self) -> None:
        self.check_conservation()
        self.check_wait()
        self.check_ride()
        self.check_service()
