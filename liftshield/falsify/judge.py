"""Run a case to its uncensored end and judge it from the passenger ledger.

The episode runs its `episode_steps`, then a bounded drain: no new arrivals, the policy and the
shield keep deciding, until every passenger of the episode has boarded and alighted (at most
DRAIN_S seconds). So a passenger who arrived late in the episode counts with the wait they really
had, not the wait so far at the end (issue 9: a 128 s wait read as 104 s). The judge reads the
Building's own records (arrival, boarding, alighting; cars' doors and loads), never the shield's
tables, and checks the promise of docs/shield.md:

- G2: no passenger waits over max_wait_s, or the shield's per-building promise where it states
  one (arrival to boarding);
- G4: no rider is aboard over ride_bound_s (boarding to alighting);
- G3: no floor's service gap exceeds service_interval_s: with someone waiting there, the time
  since the later of the last stop with doors open and room (before or after its exchange) and
  the arrival of the floor's oldest waiting passenger.

TODO(lead): eval-trust adds a drain to sim.evaluate.run_episode; this one is the falsifier's own
(it also tracks G3 per step), dedupe when both are merged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..policies import make_policy
from ..shield import ShieldConfig, ShieldedDispatcher
from ..shield.adversaries import ADVERSARIES, FAMILIES
from ..shield.config import ride_bound_s
from ..sim.building import Building
from ..sim.state import UP
from . import scenarios
from .case import FIXED, Case

DRAIN_S = 600.0  # the drain's bound: past it, whoever is still waiting counts with the wait so far


class _NoArrivals:
    def arrivals(self, step: int) -> list:
        return []


@dataclass(frozen=True)
class Outcome:
    max_wait_s: float
    max_ride_s: float
    max_gap_s: float
    violations: int  # passengers over max_wait_s
    ride_violations: int  # riders over the ride bound
    gap_violation: bool  # some floor's service gap over service_interval_s
    spawned: int
    drained_steps: int  # steps run after the episode's end
    complete: bool  # every passenger boarded and alighted within the drain
    where: str  # the worst wait: floor, direction, arrival and boarding time
    limits: tuple[float, float, float]  # (max wait, ride bound, service interval) in seconds

    @property
    def ok(self) -> bool:
        return not (self.violations or self.ride_violations or self.gap_violation)

    @property
    def score(self) -> float:
        """How close to breaking any part of the promise, 1.0 at a limit."""
        w, r, g = self.limits
        return max(self.max_wait_s / w, self.max_ride_s / r, self.max_gap_s / g)

    def objective(self, kind: str) -> float:
        """What the search climbs: "wait" (the worst wait over the limit: G2, the headline
        promise) or "any" (the score: whichever of G2, G3, G4 is closest to breaking)."""
        return self.max_wait_s / self.limits[0] if kind == "wait" else self.score

    def figures(self) -> dict:
        d = asdict(self)
        d["limits"] = list(self.limits)
        d["score"] = round(self.score, 4)
        return d

    def broken(self) -> list[str]:
        w, r, g = self.limits
        out = []
        if self.violations:
            out.append(f"G2: {self.violations} passenger(s) waited over {w:.0f} s, worst {self.max_wait_s:.0f} s ({self.where})")
        if self.ride_violations:
            out.append(f"G4: {self.ride_violations} rider(s) aboard over {r:.0f} s, worst {self.max_ride_s:.0f} s")
        if self.gap_violation:
            out.append(f"G3: a floor went {self.max_gap_s:.0f} s without a stop with room (limit {g:.0f} s)")
        return out


def make_opponent(case: Case, config, settings: ShieldConfig):
    if case.family == FIXED:
        return ADVERSARIES[case.params["name"]](config)
    if case.family == "baseline":
        return make_policy(case.params["name"], config)()
    return FAMILIES[case.family](config, settings, **case.params)


def building_for(case: Case):
    """(config, Building) of the case: its shape at the standard rates, then its scenario."""
    base = scenarios.standard_config(*case.shape)
    config, pattern, log = scenarios.build(case.scenario, case.scenario_params, base, case.seed)
    return config, Building(config, pattern, log)


def run_case(case: Case, shielded: bool = True) -> Outcome:
    settings = ShieldConfig(**case.shield)
    config, building = building_for(case)
    policy = make_opponent(case, config, settings)
    dispatcher = ShieldedDispatcher(policy, config, settings) if shielded else policy
    return run_drained(building, case.seed, dispatcher, settings)


def run_drained(building: Building, seed: int, dispatcher, settings: ShieldConfig) -> Outcome:
    c = building.config
    step_s, tpf, cap = c.step_s, c.ticks_per_floor, c.capacity
    state = building.reset(seed)
    dispatcher.reset(seed)
    last_service = [-10**9] * c.n_floors
    max_gap = 0
    drain_limit = c.episode_steps + int(DRAIN_S / step_s)
    drained = 0
    while True:
        if building.t >= c.episode_steps:
            if building.t == c.episode_steps:
                building.traffic = _NoArrivals()
            if all(p.alight >= 0 for p in building.passengers) or building.t >= drain_limit:
                break
            drained += 1
        before = [len(car.riders) for car in building.cars]
        building.step(dispatcher.decide(state))
        state = building.state()
        t = building.t
        for car, n0 in zip(building.cars, before):
            if car.tick % tpf == 0 and (car.doors or car.dwell > 0) and min(n0, len(car.riders)) < cap:
                last_service[car.tick // tpf] = t
        for f, floor in enumerate(building.queues):
            heads = [q[0].arrival for q in floor.values() if q]
            if heads:
                max_gap = max(max_gap, t - max(last_service[f], min(heads)))
    return _judge(building, settings, max_gap * step_s, drained, promised_wait_s(dispatcher, settings))


def promised_wait_s(dispatcher, settings: ShieldConfig) -> float:
    """The wait promised for this building: the shield's per-building promise where it states one
    (`Shield.promise.max_wait_s`, issue 9 item 3), else the configured max_wait_s."""
    promise = getattr(getattr(dispatcher, "shield", None), "promise", None)
    return float(getattr(promise, "max_wait_s", settings.max_wait_s))


def _judge(b: Building, settings: ShieldConfig, max_gap_s: float, drained: int, limit: float) -> Outcome:
    c, now = b.config, b.t
    step_s = c.step_s
    ride_limit = ride_bound_s(c, settings)
    worst, where, viol, ride_viol, max_ride = 0.0, "", 0, 0, 0.0
    for p in b.passengers:
        wait = ((p.board if p.board >= 0 else now) - p.arrival) * step_s
        if wait > worst:
            way = "up" if p.dest > p.origin else "down"
            boarded = f"boarded {p.board * step_s:.0f} s" if p.board >= 0 else "still waiting"
            worst, where = wait, f"floor {p.origin} {way}, arrived {p.arrival * step_s:.0f} s, {boarded}"
        viol += wait > limit
        if p.board >= 0:
            ride = ((p.alight if p.alight >= 0 else now) - p.board) * step_s
            max_ride = max(max_ride, ride)
            ride_viol += ride > ride_limit
    complete = all(p.alight >= 0 for p in b.passengers)
    return Outcome(worst, max_ride, max_gap_s, viol, ride_viol, max_gap_s > settings.service_interval_s,
                   len(b.passengers), drained, complete, where,
                   (limit, ride_limit, settings.service_interval_s))
