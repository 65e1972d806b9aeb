"""A case: everything needed to replay one falsifier episode exactly, and its JSON file form.

    {"family": "carry_away", "params": {...}, "scenario": "bursts", "scenario_params": {...},
     "seed": 10000042, "shape": [10, 3], "shield": {...ShieldConfig overrides...},
     "found": {...the figures when it was found...}, "status": "open" | "fixed", "note": "...",
     "faults": {"events": [...]},   (optional: a fault scenario, sim/faults.py; {} for none)
     "rate_scale": 0.6}             (optional: the shape's standard rates times this; 1 if absent)

`found` and `status` describe the case, they are not inputs: replaying reads the rest only.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pydantic import ValidationError

from ..errors import UsageError
from ..sim.config import one_line
from ..sim.faults import FaultError, FaultSchedule
from ..shield import ShieldConfig
from ..shield.adversaries import ADVERSARIES, FAMILIES
from .scenarios import SCENARIOS

FIXED = "fixed"  # the family of the shipped, parameterless adversaries (params: {"name": ...})
BASELINES = ("etd", "nearest", "random")  # good or blind policies, as a family "baseline"
# A policy under judgement (the promotion gate's candidate): params {"policy": a policy name or an
# ONNX path, "sha256": the file's digest}; the search then runs over scenarios and faults only.
CANDIDATE = "candidate"


MAX_RATE_SCALE = 4.0  # beyond 4 x the standard rates no shape of ours clears its queues


def check_rate_scale(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x <= MAX_RATE_SCALE


REQUIRED = {"family", "params", "scenario", "scenario_params", "seed"}


@dataclass
class Case:
    family: str
    params: dict
    scenario: str
    scenario_params: dict
    seed: int
    shape: tuple[int, int] = (10, 3)
    shield: dict = field(default_factory=dict)
    found: dict = field(default_factory=dict)
    status: str = "open"
    note: str = ""
    faults: dict = field(default_factory=dict)  # a FaultSchedule as JSON; {}: no faults
    rate_scale: float = 1.0  # the shape's standard rates times this (an envelope below them)

    def fault_schedule(self) -> FaultSchedule | None:
        return FaultSchedule.model_validate(self.faults) if self.faults else None

    def key(self) -> str:
        return f"{self.shape[0]}x{self.shape[1]}-{self.family}-{self.scenario}-{self.seed}"

    def to_json(self) -> str:
        d = asdict(self)
        d["shape"] = list(self.shape)
        if self.rate_scale == 1.0:
            del d["rate_scale"]  # files found at the standard rates stay as they were written
        return json.dumps(d, indent=1, sort_keys=True) + "\n"

    @classmethod
    def from_dict(cls, d: dict) -> "Case":
        known = set(cls.__dataclass_fields__)
        if not isinstance(d, dict) or set(d) - known or not REQUIRED <= set(d):
            raise UsageError(f"case: expected the fields {sorted(REQUIRED)} (and optionally "
                             f"{sorted(known - REQUIRED)}), got {sorted(d) if isinstance(d, dict) else d!r}")
        if not all(isinstance(d.get(k, {}), dict) for k in ("params", "scenario_params", "shield", "found",
                                                              "faults")):
            raise UsageError("case: params, scenario_params, shield, found and faults must be JSON objects")
        case = cls(**{**d, "shape": tuple(d.get("shape", (10, 3)))})
        check(case)
        return case


def check(case: Case) -> None:
    """Refuse a case naming what cannot be replayed, in one line."""
    if case.family == FIXED:
        if case.params.get("name") not in ADVERSARIES:
            raise UsageError(f"case: unknown fixed adversary {case.params.get('name')!r}")
    elif case.family == "baseline":
        if case.params.get("name") not in BASELINES:
            raise UsageError(f"case: unknown baseline {case.params.get('name')!r}")
    elif case.family == CANDIDATE:
        check_candidate(case.params)
    elif case.family not in FAMILIES:
        raise UsageError(f"case: unknown family {case.family!r} "
                         f"(known: {', '.join([*FAMILIES, FIXED, 'baseline', CANDIDATE])})")
    if case.scenario not in SCENARIOS:
        raise UsageError(f"case: unknown scenario {case.scenario!r} (known: {', '.join(SCENARIOS)})")
    if not check_rate_scale(case.rate_scale):
        raise UsageError(f"case: rate_scale must be a number in (0, {MAX_RATE_SCALE:g}], got {case.rate_scale!r}")
    if not (isinstance(case.seed, int) and case.seed >= 0):
        raise UsageError(f"case: seed must be an integer >= 0, got {case.seed!r}")
    try:  # a case written by another version (a field or a value this one lacks) says so
        ShieldConfig(**case.shield)
    except ValidationError as err:
        raise UsageError(f"case: shield: {one_line(err)}") from None
    if case.faults:
        try:
            case.fault_schedule().check(case.shape[0], case.shape[1], 2.0)
        except ValidationError as err:
            raise UsageError(f"case: faults: {one_line(err)}") from None
        except FaultError as err:
            raise UsageError(f"case: faults: {err}") from None


def file_sha256(path: str | Path) -> str:
    import hashlib

    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def check_candidate(params: dict) -> None:
    """A candidate case names its policy and, for a file, the file's digest: a replay against a
    different file than the one judged is refused, not silently run."""
    policy, digest = params.get("policy"), params.get("sha256", "")
    if not isinstance(policy, str) or not policy or set(params) - {"policy", "sha256"}:
        raise UsageError(f"case: a candidate's params are {{'policy': NAME_OR_ONNX, 'sha256': ...}}, got {params!r}")
    if policy.endswith(".onnx"):
        if not Path(policy).is_file():
            raise UsageError(f"case: candidate: no ONNX file at {policy}")
        if digest != file_sha256(policy):
            raise UsageError(f"case: candidate: {policy} is not the file this case judged (sha256 differs)")


def load_case(path: str | Path) -> Case:
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as err:
        raise UsageError(f"{p}: cannot read case ({err.strerror})") from None
    except json.JSONDecodeError as err:
        raise UsageError(f"{p}: malformed JSON ({err})") from None
    return Case.from_dict(data)


def write_case(case: Case, out: str | Path) -> Path:
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{case.key()}.json"
    p.write_text(case.to_json())
    return p
