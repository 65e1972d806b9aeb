"""The shield's outputs: a Decision per step and a typed record per intervention."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

# Rule names, in priority order; the rules are numbered this way everywhere (shield.py's
# docstring, docs/shield.md): 1 validity, 2 fallback (mode records included), 3 ride_bound,
# 4 max_wait, 5 service_interval, 6 pass unchanged (no record).
VALIDITY, FALLBACK, RIDE, MAX_WAIT, SERVICE, MODE = (
    "validity", "fallback", "ride_bound", "max_wait", "service_interval", "mode")
RULE_NUMBER = {VALIDITY: 1, FALLBACK: 2, MODE: 2, RIDE: 3, MAX_WAIT: 4, SERVICE: 5}
# Not a rule: the promise as it stands changed (cars left or returned to service, a fire recall
# began or ended); building-wide like the mode records (car -1), shield/promise.py `standing`.
PROMISE = "promise"
POLICY_MODE, FALLBACK_MODE = "policy", "fallback"


@dataclass(frozen=True, slots=True)
class Intervention:
    rule: str
    car: int  # -1 for building-wide records (mode switches)
    proposed: object  # what the policy asked for this car (any JSON value; None if missing)
    applied: int  # the floor the car was sent to (-1 for mode switches)
    reason: str
    time_s: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["proposed"] = _jsonable(self.proposed)
        return d


@dataclass(frozen=True, slots=True)
class Decision:
    targets: list[int]
    interventions: list[Intervention] = field(default_factory=list)
    mode: str = POLICY_MODE

    def to_dict(self) -> dict:
        return {"targets": list(self.targets), "mode": self.mode,
                "interventions": [i.to_dict() for i in self.interventions]}


def _jsonable(x):
    """A proposal element as JSON: ints and finite floats as numbers, anything else as text."""
    if x is None or isinstance(x, bool):
        return x
    if isinstance(x, int):
        return x
    try:
        f = float(x)
    except (TypeError, ValueError, OverflowError):
        return repr(x)[:80]
    if f != f or f in (float("inf"), float("-inf")):
        return repr(f)
    return int(f) if f.is_integer() else f
