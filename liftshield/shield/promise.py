"""What the shield promises for one building: derived from its shape, its speed and the arrival
rates, stated with its derivation and its scope, never clamped silently (docs/shield.md, "The
promise per building").

    promise = derive_promise(building_config, shield_config)   # or Shield(config).promise
    promise.max_wait_s, promise.service_interval_s, promise.in_scope, promise.summary()

The wait bound. A car sent to a floor arrives within the drive bound (the full shaft, a dwell at
every floor between, its own dwell, the step in which the shield sees the call). When the
requested bound leaves a non-negative guard `max_wait - drive_bound - margin`, a call that old is
committed whatever the cars' positions (the static guard: the default building's 56 s). When it
does not, but a car's plain run of the shaft (no stop between) plus the margin still fits, the
requested bound is kept and a call is committed by the estimated arrival of the best car instead
(`commit_by_eta`): the promise then rests on the estimate and on measurement, not on arithmetic
alone (`derived=False`). When not even the plain run fits, the requested bound cannot be promised
for every floor: the promise becomes the drive bound plus the margin (a call committed when it
appears at the latest is reached by then), and says so in `why_not`.

The load envelope is measured, not derived (docs/shield.md lists the runs); a shape that was not
measured has no envelope and is out of scope, whatever its bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..sim.config import PATTERNS, BuildingConfig
from .config import ShieldConfig, drive_bound_steps, ride_bound_s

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
    (20, 5): {"morning_rush": 0.45, "evening_rush": 0.45, "lunch_time": 0.30, "quiet": 0.15},
    (50, 10): {"morning_rush": 0.45, "evening_rush": 0.45, "lunch_time": 0.30, "quiet": 0.15},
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
    drive_bound_s: float  # worst drive of a car sent to a floor
    run_s: float  # a plain run of the whole shaft, no stop between
    guard_s: float  # the static commitment guard, max_wait - drive_bound - margin (may be < 0)
    service_guard_s: float  # the same for the service interval (may be < 0)
    commit_by_eta: bool  # calls committed by the best car's estimated arrival, not the static guard
    derived: bool  # the wait bound follows from the arithmetic alone (static guard >= 0)
    envelope: dict[str, float] | None  # measured per-step rates per pattern; None: not measured
    rates: dict[str, float]  # the building's configured per-step rates
    standard: dict[str, float]  # the shape's standard rates (scaled by cars)
    in_scope: bool  # the configured rates lie inside a measured envelope for this shape
    why_not: str  # "" when in scope and the requested bound is kept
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
        how = "static guard" if not self.commit_by_eta else "commitment by ETA"
        basis = "derived" if self.derived else "measured"
        kept = "" if self.max_wait_s == self.requested_wait_s else \
            f" (requested {self.requested_wait_s:.0f} s cannot hold)"
        return (f"promise {self.n_floors}x{self.n_elevators}: max wait {self.max_wait_s:.0f} s{kept}, "
                f"service interval {self.service_interval_s:.0f} s, ride {self.ride_bound_s:.0f} s; "
                f"{how}, {basis}; {scope}")

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def _bound(requested: float, run_s: float, drive_s: float, margin: float) -> float:
    """The bound kept for a requested one: itself while a plain run of the shaft fits, else the
    drive bound plus the margin (rounded up to whole steps' worth of seconds)."""
    if run_s + margin <= requested:
        return requested
    return float(math.ceil(drive_s + margin))


def derive_promise(config: BuildingConfig, settings: ShieldConfig | None = None) -> Promise:
    s = settings or ShieldConfig()
    c = config
    step = c.step_s
    drive_s = drive_bound_steps(c) * step
    run_s = ((c.n_floors - 1) * c.ticks_per_floor + c.dwell_steps + 1) * step
    margin = s.guard_margin_s
    wait = _bound(s.max_wait_s, run_s, drive_s, margin)
    service = _bound(s.service_interval_s, run_s, drive_s, margin)
    guard = wait - drive_s - margin
    service_guard = service - drive_s - margin
    lines = [
        f"drive bound = ((floors-1)*ticks_per_floor + (floors-2)*dwell + dwell + 1) * step"
        f" = (({c.n_floors - 1})*{c.ticks_per_floor} + {max(0, c.n_floors - 2)}*{c.dwell_steps}"
        f" + {c.dwell_steps} + 1) * {step:g} = {drive_s:.0f} s",
        f"plain run of the shaft = ((floors-1)*ticks_per_floor + dwell + 1) * step = {run_s:.0f} s",
    ]
    if guard >= 0 and wait == s.max_wait_s:
        lines.append(f"static guard = {wait:.0f} - {drive_s:.0f} - {margin:.0f} = {guard:.0f} s >= 0:"
                     f" a call that old is committed whatever the cars' positions")
    elif wait == s.max_wait_s:
        lines.append(f"static guard = {wait:.0f} - {drive_s:.0f} - {margin:.0f} = {guard:.0f} s < 0:"
                     f" not used; a call is committed once its wait + {s.eta_reserve:g} x the best car's ETA"
                     f" + {margin:.0f} s"
                     f" reaches the bound (the plain run {run_s:.0f} s + {margin:.0f} s fits in it)")
    else:
        lines.append(f"plain run {run_s:.0f} s + margin {margin:.0f} s > requested {s.max_wait_s:.0f} s:"
                     f" the bound is the drive bound + margin = {wait:.0f} s (committed by ETA,"
                     f" at the latest when a call appears)")
    if service != s.service_interval_s:
        lines.append(f"service interval: plain run + margin > requested {s.service_interval_s:.0f} s,"
                     f" kept at drive bound + margin = {service:.0f} s")
    ride = ride_bound_s(c, s)
    lines.append(f"ride bound = ride_guard {s.ride_guard_s:.0f} + 2 * drive bound = {ride:.0f} s")
    rates = {p: c.traffic.rate(p) for p in PATTERNS}
    same_car = all(getattr(c, k) == getattr(_MEASURED_WITH, k)
                   for k in ("capacity", "step_s", "speed_floors_per_step", "dwell_steps", "episode_steps"))
    same_bounds = s.max_wait_s == 120.0 and s.service_interval_s == 90.0
    envelope = MEASURED_ENVELOPES.get((c.n_floors, c.n_elevators)) if same_car and same_bounds else None
    reasons = []
    if wait != s.max_wait_s:
        reasons.append(f"the requested {s.max_wait_s:.0f} s cannot hold: a plain run of the shaft"
                       f" takes {run_s:.0f} s")
    if envelope is None:
        reasons.append("no measured envelope for this building (shape, cars' speed/dwell/capacity"
                       " or bounds differ from a measured one)")
    else:
        over = [f"{p} {rates[p]:g}/step > {envelope[p]:g}" for p in PATTERNS if rates[p] > envelope[p] + 1e-9]
        if over:
            reasons.append("rates outside the envelope: " + ", ".join(over))
    in_scope = envelope is not None and not any(r.startswith("rates") for r in reasons)
    return Promise(
        n_floors=c.n_floors, n_elevators=c.n_elevators, max_wait_s=wait, service_interval_s=service,
        ride_bound_s=ride, requested_wait_s=s.max_wait_s, drive_bound_s=drive_s, run_s=run_s,
        guard_s=guard, service_guard_s=service_guard, commit_by_eta=guard < 0 or wait != s.max_wait_s,
        derived=guard >= 0,
        envelope=None if envelope is None else dict(envelope), rates=rates,
        standard=standard_rates(c), in_scope=in_scope, why_not="; ".join(reasons),
        derivation=tuple(lines))
