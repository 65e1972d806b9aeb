"""What the shield promises for one building: derived from its shape, its speed and the arrival
rates, stated with its derivation and its scope, never clamped silently (docs/shield.md, "The
promise per building").

    promise = derive_promise(building_config, shield_config)   # or Shield(config).promise
    promise.max_wait_s, promise.service_interval_s, promise.in_scope, promise.summary()

The wait bound. A car sent to a floor arrives within the drive bound (the full shaft, a dwell at
every floor between, its own dwell, the step in which the shield sees the call). While the
requested bound leaves a non-negative guard `max_wait - drive_bound - margin`, a call that old is
committed whatever the cars' positions (the static guard: the default building's 56 s), and the
requested bound is the promise. Where the stop-everywhere drive leaves no guard (from 15 floors up
for the 90 s interval, from 20 floors up for 120 s), committed cars run express (hall-call bypass:
`express`, sim/targets.py `Command`): they stop only for their riders' floors, so their drive bound
is the shaft plus at most `capacity` stops (96 s at 20 floors), and the requested bound is derived
from that one (20 x 5: 120 - 96 - 8 = 16 s of guard). Where the stop-everywhere guard for the wait
is negative, every call is also committed when it appears (`commit_at_call`), as before: early,
within the guard, and moved to any car whose own target serves it in time. Where even the express
drive leaves no guard (50 floors: 216 s), the requested bound cannot be derived: the shield
promises the stop-everywhere drive bound plus the margin instead (304 s at 50 floors; express is
not used there: not measured), saying so in `why_not`. Nothing is clamped.

The load envelope is measured, not derived (docs/shield.md lists the runs); a shape that was not
measured has no envelope and is out of scope, whatever its bound.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

from ..sim.config import PATTERNS, BuildingConfig
from .config import ShieldConfig, drive_bound_steps, express_drive_bound_steps, ride_bound_s

STANDARD_CARS = 3  # the default building's, whose rates are the source chapter's


def standard_rates(config: BuildingConfig) -> dict[str, float]:
    """The standard arrival rates of a shape, per 2 s step and pattern: the default building's
    rates per car, scaled by the number of cars (5 cars: 5/3 of the default rates)."""
    base = BuildingConfig().traffic
    return {p: round(base.rate(p) * config.n_elevators / STANDARD_CARS, 4) for p in PATTERNS}


# The measured envelopes, per (floors, cars) with the default speed, dwell, capacity and bounds:
# per pattern, the highest per-step rate at which the shape's promise held for every shipped
# adversary and `random` on fresh seeds with the waits followed past the episode end
# (tests/shield_sweep.py; figures and commands in docs/shield.md).
MEASURED_ENVELOPES: dict[tuple[int, int], dict[str, float]] = {
    (10, 3): {"morning_rush": 0.45, "evening_rush": 0.45, "lunch_time": 0.30, "quiet": 0.24},
    # 304 s held: worst 268 s (seeds 500..509) and 274 s (holdout 7000..7009), every adversary.
    (50, 10): {"morning_rush": 0.45, "evening_rush": 0.45, "lunch_time": 0.30, "quiet": 0.15},
}
# Shapes measured where the bound did NOT hold for every adversary: why, in one line.
NOT_HELD: dict[tuple[int, int], str] = {
    (20, 5): "measured at the default rates: not held, a fixed panel of the falsifier's families found 2 of"
             " 1,000 fresh episodes over 120 s against this shield (653,000,000.., worst 134 s, where"
             " nearest-car alone breaks both; session 30: a young call goes on a committed car's sweep before a"
             " car that carries riders away; on the same 1,000 the shield before it breaks only the 130 s one"
             " and keeps the other at 72 s), and 8 of the 177 kept falsifier cases break it (122-144 s); before that rule"
             " the search found 5 of 2,500 fresh episodes over 120 s (648,000,000.., worst 144 s, session 25),"
             " and shielded ETD at the evening rush (seed 55638) waited 184 s where ETD alone keeps 134 s and"
             " nearest-car alone 150 s (session 29; 86 s since session 30);"
             " nor below them: session 26's search at 0.8 x the rates found 1 of 960 fresh episodes over 120 s"
             " (650,000,000.., 132 s, white box under bursts, where nearest-car alone keeps 76 s);"
             " the option fallback_plan=\"best\" (not the default): 1 of 2,400 (651,000,000.., 126 s; session 27),"
             " 3 of 2,232 as revised in session 28 (652,000,000.., 140 s; the default breaks 1 of the 3 the same way);"
             " session 24's shield: 8 of 2,328 (647,000,000.., worst 150 s; this shield keeps all 8),"
             " 17 of 164 kept cases; session 23's shield: 7 of 2,136"
             " (646,000,000.., worst 168 s, where nearest-car alone breaks 5 of the 7) and 13 of 2,256 against an earlier"
             " version of it (645,000,000.., 172 s, under bursts; session 22's shield breaks 12 of them);"
             " session 22: 5 of 1,680 (644,000,000.., 134 s, under bursts)"
             " and 5 of 2,184 against session 21's (643,000,000.., 146 s, each shield holding"
             " 3 of the other's finds), and in session 23 26 of the 156 kept falsifier cases broke it (122-172 s), as does"
             " shielded ETD on a fresh comparison seed (126 s where ETD alone keeps 96 s), though two fixed panels of the"
             " falsifier's families found 0 of 5,000 fresh episodes over 120 s (seeds 641,000,000.. and"
             " 642,000,000.., worst 120 s, session 21; session 20's shield 0 of the same 5,000); session"
             " 20: 3 of 2,500 on 640,000,000.."
             " (158 s); session 19: 4 of 2,500 on 638,000,000.. (130 s; session 18's"
             " shield 2 of the same 2,500, 136 s); session 18:"
             " 3 of 2,500 on 636,000,000.. (138 s; session 17's shield 3, 156 s); the search:"
             " 144 s, 8 of 3,096 fresh episodes against session 18's shield (635,000,000..), 148 s, 5 of"
             " 5,000 against session 17's shield (633,000,000..;"
             " session 16's shield 1 of the same 5,000, 136 s, each holding the other's finds); on 629,000,000.."
             " 9 of 5,000 against an earlier version of it (170 s), 17 against session 16's shield;"
             " session 16's shield 27 of 5,000 on 626,000,000.. (146 s); session 9: 73 of 5,000;"
             " adversaries 154 s, 11 of 640 episodes on holdout seeds 13000..13019; nor below them"
             " (0.6 x the rates, tuning seeds: 4 of 1,000 against session 16's shield, 144 s;"
             " session 18's shield still broke 1 of them, 138 s) (docs/shield.md)",
}
# Shapes in scope where the falsifier found counterexamples on fresh seeds, against this shield or
# the ones before it: the promise is stated with them, never as if it were proven (docs/shield.md,
# "Falsifier").
FALSIFIED: dict[tuple[int, int], str] = {
    (10, 3): "not proven: no counterexample against this shield in session 14's 15,000 fresh falsifier"
             " episodes (worst wait 116 s) nor in 5,000 more at session 26 (649,000,000.., worst 110 s), while the shields before it were falsified (session 13's: a floor"
             " 94 s without a stop in 10,000 fresh episodes; session 14's tuning search found against it"
             " waits up to 126 s and gaps up to 108 s, repaired since)",
}
_MEASURED_WITH = BuildingConfig()  # the speed, dwell, capacity and step the envelopes hold for


@dataclass(frozen=True)
class Promise:
    n_floors: int
    n_elevators: int
    max_wait_s: float  # no passenger waits longer (inside the envelope)
    service_interval_s: float  # no floor with demand goes longer without a stop with room
    ride_bound_s: float  # no rider stays aboard longer
    requested_wait_s: float  # what ShieldConfig asked for
    drive_bound_s: float  # worst drive of a car sent to a floor (express where `express`)
    run_s: float  # a plain run of the whole shaft, no stop between
    guard_s: float  # the static commitment guard, max_wait - drive_bound - margin (may be < 0)
    service_guard_s: float  # the same for the service interval (may be < 0)
    commit_at_call: bool  # every call committed when it appears (the requested bound's guard < 0)
    express: bool  # committed cars run express (hall-call bypass) to keep the requested bounds
    envelope: dict[str, float] | None  # measured per-step rates per pattern; None: not measured
    rates: dict[str, float]  # the building's configured per-step rates
    standard: dict[str, float]  # the shape's standard rates (scaled by cars)
    in_scope: bool  # the configured rates lie inside a measured envelope for this shape
    why_not: str  # "" when in scope and the requested bound is kept
    falsified: str = ""  # in scope, with the falsifier's record (FALSIFIED): what it found, and against which shield
    derivation: tuple[str, ...] = field(default=())

    def covers(self, pattern: str, rate: float | None = None) -> bool:
        """Whether the pattern at this per-step rate (default: the configured one) is inside
        the measured envelope."""
        if self.envelope is None or pattern not in self.envelope:
            return False
        r = self.rates[pattern] if rate is None else rate
        return r <= self.envelope[pattern] + 1e-9

    def summary(self) -> str:
        scope = "in scope" if self.in_scope else f"OUT OF SCOPE ({self.why_not})"
        if self.in_scope and self.falsified:
            scope += f", but {self.falsified}"
        how = f"guard {self.guard_s:.0f} s" if not self.commit_at_call else "calls committed on arrival"
        if self.express:
            how += ", committed cars run express"
        kept = "" if self.max_wait_s == self.requested_wait_s else \
            f" (requested {self.requested_wait_s:.0f} s not derivable)"
        return (f"promise {self.n_floors}x{self.n_elevators}: max wait {self.max_wait_s:.0f} s{kept}, "
                f"service interval {self.service_interval_s:.0f} s, ride {self.ride_bound_s:.0f} s; "
                f"{how}; {scope}")

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _bound(requested: float, drive_s: float, margin: float) -> float:
    """The bound kept for a requested one: itself while the drive bound and the margin fit in
    it, else the drive bound plus the margin (a call committed when it appears is reached by then)."""
    if drive_s + margin <= requested:
        return requested
    return float(math.ceil(drive_s + margin))


def derive_promise(config: BuildingConfig, settings: ShieldConfig | None = None) -> Promise:
    s = settings or ShieldConfig()
    c = config
    step = c.step_s
    stops_s = drive_bound_steps(c) * step
    express_s = express_drive_bound_steps(c) * step
    run_s = ((c.n_floors - 1) * c.ticks_per_floor + c.dwell_steps + 1) * step
    margin = s.guard_margin_s
    # Express runs (hall-call bypass for committed cars) where the stop-everywhere drive leaves
    # no guard for a requested bound and the express drive does: a tall building's committed car
    # is never captured on its way, and the drive it needs is the shaft plus its riders' stops.
    needed = stops_s + margin > min(s.max_wait_s, s.service_interval_s)
    express = needed and express_s + margin <= s.max_wait_s
    drive_s = express_s if express else stops_s
    wait = _bound(s.max_wait_s, drive_s, margin)
    # Where a stop-everywhere drive leaves no guard for the wait, every call is committed when it
    # appears (the tall building's rule, kept with express runs: committing early is within the
    # guard, and it leaves the controller's plan alone where a car of its own serves in time).
    at_call = stops_s + margin > s.max_wait_s
    service = _bound(s.service_interval_s, drive_s, margin)
    # Where even the drive bound leaves the interval no guard, keeping `drive + margin` would need
    # every floor with demand committed at its first second: a car per floor, where the shield
    # holds one commitment per car and commits calls on arrival against the wait bound. What is
    # kept there is the wait bound itself: a floor's oldest passenger boards by then, and that
    # boarding is a stop with room (G2 implies G3 at the wait bound).
    no_service_guard = service != s.service_interval_s
    if no_service_guard:
        service = max(service, wait)
    guard = wait - drive_s - margin
    service_guard = service - drive_s - margin
    lines = [
        f"drive bound, a stop at every floor = ((floors-1)*ticks_per_floor + (floors-2)*dwell + dwell + 1)"
        f" * step = (({c.n_floors - 1})*{c.ticks_per_floor} + {max(0, c.n_floors - 2)}*{c.dwell_steps}"
        f" + {c.dwell_steps} + 1) * {step:g} = {stops_s:.0f} s",
        f"plain run of the shaft = ((floors-1)*ticks_per_floor + dwell + 1) * step = {run_s:.0f} s",
    ]
    if express:
        lines.append(
            f"{stops_s:.0f} + {margin:.0f} s margin > {min(s.max_wait_s, s.service_interval_s):.0f} s:"
            f" committed cars run express (hall-call bypass: they stop only for their riders' floors"
            f" and board only at the committed floor); express drive bound = ((floors-1)*ticks_per_floor"
            f" + min(capacity, floors-2)*dwell + dwell + 1) * step = (({c.n_floors - 1})*{c.ticks_per_floor}"
            f" + {min(c.capacity, max(0, c.n_floors - 2))}*{c.dwell_steps} + {c.dwell_steps} + 1) * {step:g}"
            f" = {express_s:.0f} s, the drive bound below")
    if wait == s.max_wait_s:
        lines.append(f"static guard = {wait:.0f} - {drive_s:.0f} - {margin:.0f} = {guard:.0f} s:"
                     f" a call that old is committed whatever the cars' positions")
        if at_call:
            lines.append(f"{stops_s:.0f} + {margin:.0f} > {s.max_wait_s:.0f} s: every call is committed"
                         f" when it appears (within the guard), to a car whose own target serves it in"
                         f" time if there is one, else the best ETA")
    else:
        lines.append(f"static guard = {s.max_wait_s:.0f} - {drive_s:.0f} - {margin:.0f}"
                     f" = {s.max_wait_s - drive_s - margin:.0f} s < 0: the requested {s.max_wait_s:.0f} s"
                     f" cannot be derived; every call is committed when it appears, to the car with"
                     f" the best ETA, and the bound is drive bound + margin = {wait:.0f} s")
    if no_service_guard:
        lines.append(f"service interval: drive bound + margin = {drive_s + margin:.0f} s > requested"
                     f" {s.service_interval_s:.0f} s, no guard: only a floor committed at its first"
                     f" second of demand would keep it (a car per floor with demand); the interval kept"
                     f" is the wait bound, {service:.0f} s: a floor's oldest passenger boards by then,"
                     f" a stop with room")
    ride = ride_bound_s(c, s)
    lines.append(f"ride bound = ride_guard {s.ride_guard_s:.0f} + 2 * drive bound = {ride:.0f} s")
    rates = {p: c.traffic.rate(p) for p in PATTERNS}
    same_car = all(getattr(c, k) == getattr(_MEASURED_WITH, k)
                   for k in ("capacity", "step_s", "speed_floors_per_step", "dwell_steps", "episode_steps",
                             "boarding_s_per_passenger"))
    same_bounds = s.max_wait_s == 120.0 and s.service_interval_s == 90.0
    envelope = MEASURED_ENVELOPES.get((c.n_floors, c.n_elevators)) if same_car and same_bounds else None
    reasons = []
    if wait != s.max_wait_s:
        reasons.append(f"the requested {s.max_wait_s:.0f} s cannot be derived: the drive bound is"
                       f" {drive_s:.0f} s (a plain run of the shaft {run_s:.0f} s)")
    known = NOT_HELD.get((c.n_floors, c.n_elevators)) if same_car and same_bounds else None
    if known:
        reasons.append(known)
    elif envelope is None:
        reasons.append("no measured envelope for this building (shape, cars' speed/dwell/capacity"
                       " or bounds differ from a measured one)")
    else:
        over = [f"{p} {rates[p]:g}/step > {envelope[p]:g}" for p in PATTERNS if rates[p] > envelope[p] + 1e-9]
        if over:
            reasons.append("rates outside the envelope: " + ", ".join(over))
    in_scope = envelope is not None and not known and not any(r.startswith("rates") for r in reasons)
    return Promise(
        n_floors=c.n_floors, n_elevators=c.n_elevators, max_wait_s=wait, service_interval_s=service,
        ride_bound_s=ride, requested_wait_s=s.max_wait_s, drive_bound_s=drive_s, run_s=run_s,
        guard_s=guard, service_guard_s=service_guard, commit_at_call=at_call,
        express=express,
        envelope=None if envelope is None else dict(envelope), rates=rates,
        standard=standard_rates(c), in_scope=in_scope, why_not="; ".join(reasons),
        falsified=FALSIFIED.get((c.n_floors, c.n_elevators), "") if in_scope else "",
        derivation=tuple(lines))


@dataclass(frozen=True)
class Standing:
    """What the promise is right now, with k of n cars in normal service and with or without a
    fire recall (`standing(promise, k, recall)`); the shield states it in its status and records
    a `promise` event whenever it changes."""

    cars_in_service: int
    n_elevators: int
    fire_recall: bool
    max_wait_s: float | None  # None: suspended (fire recall, or no car in service)
    in_scope: bool
    reason: str

    @property
    def suspended(self) -> bool:
        return self.max_wait_s is None

    def summary(self) -> str:
        k, n = self.cars_in_service, self.n_elevators
        if self.suspended:
            return f"wait promise suspended: {self.reason}"
        scope = "in scope" if self.in_scope else "OUT OF SCOPE"
        return f"{k} of {n} cars in service: max wait {self.max_wait_s:.0f} s ({self.reason}); {scope}"

    def to_dict(self) -> dict:
        return {**self.__dict__, "suspended": self.suspended, "summary": self.summary()}


def standing(promise: Promise, in_service: int, fire_recall: bool = False) -> Standing:
    """The promise degraded by the cars in service (docs/shield.md, "Cars out of service").

    The wait bound rests on the drive bound of one car sent to a floor, which does not depend on
    how many cars there are; what the number of cars sets is the load the group can carry. So
    with k of n cars in service: a call made after the loss is committed at the same guard and
    reached within the same bound, inside the envelope scaled by k/n (each car's share); a
    passenger already waiting when their committed car left service has their commitment moved
    at once to a car in service, which reaches them within one more drive bound, so the bound
    for everyone waiting while fewer cars serve is max_wait + drive bound + margin. During a
    fire recall (hall calls refused) and with no car in service nothing is promised."""
    n = promise.n_elevators
    k = max(0, min(n, in_service))
    if fire_recall:
        return Standing(k, n, True, None, False, "fire recall: hall calls refused, cars recalled")
    if k == 0:
        return Standing(0, n, False, None, False, "no car in normal service")
    if k == n:
        return Standing(k, n, False, promise.max_wait_s, promise.in_scope,
                        "every car in service: the building's promise")
    margin = promise.max_wait_s - promise.drive_bound_s - promise.guard_s
    bound = float(math.ceil(promise.max_wait_s + promise.drive_bound_s + margin))
    share = k / n
    in_scope = promise.in_scope and promise.envelope is not None and all(
        promise.rates[p] <= promise.envelope[p] * share + 1e-9 for p in PATTERNS)
    scaled = ", ".join(f"{p} {promise.envelope[p] * share:.2f}" for p in PATTERNS) \
        if promise.envelope is not None else "none measured"
    return Standing(k, n, False, bound, in_scope,
                    f"{promise.max_wait_s:.0f} s + drive bound {promise.drive_bound_s:.0f} s + margin"
                    f" {margin:.0f} s for a passenger whose car left service; envelope x {k}/{n}: {scaled}")


def judge_waits(building, promise: Promise) -> dict[str, int]:
    """Every passenger of a (faulted) run judged against the promise as it stood during their
    wait, from the passenger ledger and the building's record of cars in service, never from the
    shield's tables. A wait that overlapped a suspended promise (fire recall, no car in service)
    is `suspended`, not judged; any other is judged against the largest bound that stood during
    it (`standing`), and `over` counts those beyond it. Refused passengers (their call cancelled
    by a recall) are suspended by construction."""
    changes = building.service_changes
    step_s, now = building.config.step_s, building.t
    starts = [s for s, _k, _r in changes]
    bounds = [standing(promise, k, r).max_wait_s for _s, k, r in changes]
    judged = over = suspended = 0
    worst = 0.0
    for p in building.passengers:
        end = p.board if p.board >= 0 else p.left if p.left >= 0 else now
        lo = bisect.bisect_right(starts, p.arrival) - 1
        hi = bisect.bisect_right(starts, max(p.arrival, end - 1)) - 1
        seg = bounds[max(lo, 0):hi + 1]
        if any(b is None for b in seg) or (p.board < 0 and p.left >= 0):
            suspended += 1
            continue
        judged += 1
        wait = (end - p.arrival) * step_s
        if wait > max(seg):
            over += 1
        worst = max(worst, wait)
    return {"judged": judged, "over_promise": over, "suspended": suspended,
            "worst_judged_wait_s": worst}
