"""Run a case to its uncensored end and judge it from the passenger ledger.

The episode runs its `episode_steps`, then a bounded drain: no new arrivals, the policy and the
shield keep deciding, until every passenger of the episode has boarded and alighted (at most
DRAIN_S seconds). So a passenger who arrived late in the episode counts with the wait they really
had, not the wait so far at the end (issue 9: a 128 s wait read as 104 s). The judge reads the
Building's own records (arrival, boarding, alighting; cars' doors and loads), never the shield's
tables, and checks the promise of docs/shield.md:

- G2: no passenger waits over max_wait_s (arrival to boarding);
- G4: no rider is aboard over ride_bound_s (boarding to alighting);
- G3: no floor's service gap exceeds service_interval_s: with someone waiting there, the time
  since the later of the last stop with doors open and room (before or after its exchange) and
  the arrival of the floor's oldest waiting passenger.
Where the shield states a per-building promise (`Shield.promise`), its max wait and service
interval are the limits.

The drain is sim.evaluate's (`drain_building`, the one behind `liftshield eval`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from ..policies import make_policy
from ..shield import Shield, ShieldConfig, ShieldedDispatcher
from ..shield.adversaries import ADVERSARIES, FAMILIES
from ..shield.config import ride_bound_s
from ..shield.promise import judge_waits
from ..sim.building import Building
from ..sim.evaluate import MAX_DRAIN_S, drain_building
from ..sim.state import UP
from . import scenarios
from .case import CANDIDATE, FIXED, Case

DRAIN_S = MAX_DRAIN_S  # past it, whoever is still waiting counts with the wait so far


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
    if case.family == CANDIDATE:
        return make_policy(case.params["policy"], config)()
    return FAMILIES[case.family](config, settings, **case.params)


def building_for(case: Case):
    """(config, Building) of the case: its shape at the standard rates (times its rate_scale),
    then its scenario."""
    base = scenarios.standard_config(*case.shape)
    config, pattern, log = scenarios.build(case.scenario, case.scenario_params, base, case.seed,
                                           case.rate_scale)
    return config, Building(config, pattern, log, case.fault_schedule())


def run_case(case: Case, shielded: bool = True) -> Outcome:
    settings = ShieldConfig(**case.shield)
    config, building = building_for(case)
    policy = make_opponent(case, config, settings)
    if shielded:
        dispatcher = ShieldedDispatcher(policy, config, settings)
        return run_drained(building, case.seed, dispatcher, settings)
    # Unshielded (the fallback-alone reference), judged against the same promise as shielded runs.
    return run_drained(building, case.seed, policy, settings, Shield(config, settings))


class _ServiceGaps:
    """G3 from the building, step by step: per floor the last step a car stood there with doors
    open and room (before or after its exchange), and the longest gap seen (steps)."""

    def __init__(self, building: Building):
        self.b = building
        self.last = [-10**9] * building.config.n_floors
        self.loads: list[int] | None = None
        self.max_gap = 0

    def before(self) -> None:
        self.loads = [len(car.riders) for car in self.b.cars]

    def after(self) -> None:
        if self.loads is None:
            return
        b, c = self.b, self.b.config
        tpf, t = c.ticks_per_floor, b.t
        for car, n0 in zip(b.cars, self.loads):
            if car.tick % tpf == 0 and (car.doors or car.dwell > 0) and min(n0, len(car.riders)) < c.capacity:
                self.last[car.tick // tpf] = t
        for f, floor in enumerate(b.queues):
            heads = [q[0].arrival for q in floor.values() if q]
            if heads:
                self.max_gap = max(self.max_gap, t - max(self.last[f], min(heads)))
        self.loads = None


def run_drained(building: Building, seed: int, dispatcher, settings: ShieldConfig,
                shield: Shield | None = None) -> Outcome:
    """The episode, then the drain of sim.evaluate (no arrivals, until everyone has alighted,
    at most DRAIN_S), tracking service gaps at every step of both. The limits are `shield`'s
    promise (default: the dispatcher's shield, if it has one)."""
    state = building.reset(seed)
    dispatcher.reset(seed)
    gaps = _ServiceGaps(building)

    def decide(state):
        gaps.after()  # the step before this decision
        gaps.before()
        return dispatcher.decide(state)

    for _ in range(building.config.episode_steps):
        building.step(decide(state))
        state = building.state()
    drained = drain_building(building, decide, DRAIN_S)
    gaps.after()
    shield = shield or getattr(dispatcher, "shield", None)
    out = _judge(building, settings, gaps.max_gap * building.config.step_s, drained,
                 promised(shield, settings, "max_wait_s"), promised(shield, settings, "service_interval_s"))
    if len(building.service_changes) > 1 and shield is not None:
        out = _judge_faulted(building, shield, out)
    return out


def _judge_faulted(b: Building, shield, out: Outcome) -> Outcome:
    """A run where cars left service (or a fire recall came): G2 against the promise as it stood
    during each wait (shield/promise.py judge_waits: suspended waits are not judged); G4 only for
    rides while every car was in service (a stuck car's riders wait for the repair, whatever the
    dispatcher does); G3 not judged (no degraded service interval is derived)."""
    verdict = judge_waits(b, shield.promise)
    starts = [s for s, _k, _r in b.service_changes] + [10**12]
    normal = [(s, starts[i + 1]) for i, (s, k, r) in enumerate(b.service_changes)
              if k == b.config.n_elevators and not r]
    ride_limit, now = out.limits[1], b.t
    ride_viol = 0
    for p in b.passengers:
        if p.board >= 0:
            end = p.alight if p.alight >= 0 else p.left if p.left >= 0 else now
            inside = any(a <= p.board and end <= z for a, z in normal)
            ride_viol += inside and (end - p.board) * b.config.step_s > ride_limit
    # The search climbs the worst wait that is judged (a suspended one cannot break the promise).
    return replace(out, max_wait_s=verdict["worst_judged_wait_s"], violations=verdict["over_promise"],
                   ride_violations=ride_viol, gap_violation=False,
                   where=out.where + f"; faults: {verdict['suspended']} wait(s) suspended (not judged),"
                                     f" the worst judged {verdict['worst_judged_wait_s']:.0f} s")


def promised(shield, settings: ShieldConfig, name: str) -> float:
    """What is promised for this building: the shield's per-building promise where it states one
    (`Shield.promise.max_wait_s` / `.service_interval_s`, issue 9 item 3), else the setting."""
    return float(getattr(getattr(shield, "promise", None), name, getattr(settings, name)))


def _judge(b: Building, settings: ShieldConfig, max_gap_s: float, drained: int, limit: float,
           interval: float) -> Outcome:
    c, now = b.config, b.t
    step_s = c.step_s
    ride_limit = ride_bound_s(c, settings)
    worst, where, viol, ride_viol, max_ride = 0.0, "", 0, 0, 0.0
    for p in b.passengers:
        # A passenger a fire recall refused stopped waiting then (p.left: sim/building.py).
        wait = ((p.board if p.board >= 0 else p.left if p.left >= 0 else now) - p.arrival) * step_s
        if wait > worst:
            way = "up" if p.dest > p.origin else "down"
            boarded = (f"boarded {p.board * step_s:.0f} s" if p.board >= 0 else
                       f"refused {p.left * step_s:.0f} s" if p.left >= 0 else "still waiting")
            worst, where = wait, f"floor {p.origin} {way}, arrived {p.arrival * step_s:.0f} s, {boarded}"
        viol += wait > limit
        if p.board >= 0:
            ride = ((p.alight if p.alight >= 0 else now) - p.board) * step_s
            max_ride = max(max_ride, ride)
            ride_viol += ride > ride_limit
    complete = all(p.alight >= 0 for p in b.passengers)
    return Outcome(worst, max_ride, max_gap_s, viol, ride_viol, max_gap_s > interval,
                   len(b.passengers), drained, complete, where, (limit, ride_limit, interval))
