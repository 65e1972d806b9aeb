"""Building and episode configuration: validated at construction, loadable from TOML."""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from . import limits as L
from .faults import FaultRates

PATTERNS = ("morning_rush", "evening_rush", "lunch_time", "quiet")


class ConfigError(ValueError):
    """A configuration problem, phrased as one line naming the field."""


class DayPhase(BaseModel):
    """One phase of a day profile: a pattern held for a number of steps."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    pattern: Literal["morning_rush", "evening_rush", "lunch_time", "quiet"]
    steps: int = Field(gt=0, le=L.MAX_EPISODE_STEPS)


# A compressed working day: the default `--scenario day` chains these phases.
DEFAULT_DAY = (
    DayPhase(pattern="quiet", steps=60),
    DayPhase(pattern="morning_rush", steps=120),
    DayPhase(pattern="lunch_time", steps=90),
    DayPhase(pattern="evening_rush", steps=120),
    DayPhase(pattern="quiet", steps=60),
)


class TrafficConfig(BaseModel):
    """Per-step Poisson arrival rates of each named pattern (passengers per step)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    morning_rush: float = Field(0.45, ge=0, le=L.MAX_RATE)
    evening_rush: float = Field(0.45, ge=0, le=L.MAX_RATE)
    lunch_time: float = Field(0.30, ge=0, le=L.MAX_RATE)
    quiet: float = Field(0.15, ge=0, le=L.MAX_RATE)
    day: tuple[DayPhase, ...] = Field(DEFAULT_DAY, max_length=L.MAX_DAY_PHASES)

    def rate(self, pattern: str) -> float:
        return float(getattr(self, pattern))


class BuildingConfig(BaseModel):
    """The building. Defaults are the source chapter's: 10 floors, 3 cars, capacity 8."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    # Bounds: sim/limits.py (one table for the config and the wire).
    n_floors: int = Field(10, ge=2, le=L.MAX_FLOORS)
    n_elevators: int = Field(3, ge=1, le=L.MAX_CARS)
    capacity: int = Field(8, ge=1, le=L.MAX_CAPACITY)
    step_s: float = Field(2.0, ge=L.MIN_STEP_S, le=L.MAX_STEP_S)
    speed_floors_per_step: float = Field(0.5, ge=L.MIN_SPEED, le=1)
    episode_steps: int = Field(300, gt=0, le=L.MAX_EPISODE_STEPS)
    dwell_steps: int = Field(1, ge=0, le=L.MAX_DWELL_STEPS)
    start_floor: int = Field(0, ge=0)
    # Seconds each passenger takes to alight or board; 0 (today's model) moves a whole queue in
    # one step. Above 0 a stop exchanges step_s / this many passengers a step and holds its doors
    # open while anyone is left to move.
    boarding_s_per_passenger: float = Field(0.0, ge=0, le=L.MAX_STEP_S, allow_inf_nan=False)
    traffic: TrafficConfig = TrafficConfig()
    faults: FaultRates = FaultRates()  # random failures and repairs (none by default)

    @model_validator(mode="after")
    def _check(self) -> "BuildingConfig":
        ticks = 1.0 / self.speed_floors_per_step
        if abs(ticks - round(ticks)) > 1e-9:
            raise ValueError("speed_floors_per_step must be 1/k for a whole k (cars land on floors)")
        if self.start_floor >= self.n_floors:
            raise ValueError(f"start_floor {self.start_floor} is not below n_floors {self.n_floors}")
        return self

    @property
    def ticks_per_floor(self) -> int:
        return round(1.0 / self.speed_floors_per_step)

    def with_shape(self, n_floors: int | None = None, n_elevators: int | None = None) -> "BuildingConfig":
        data = self.model_dump()
        if n_floors is not None:
            data["n_floors"] = n_floors
        if n_elevators is not None:
            data["n_elevators"] = n_elevators
        return make_config(data)


_LATER_FIELDS = ("boarding_s_per_passenger", "faults")


def config_digest(config: BuildingConfig) -> str:
    """A short digest of every field (canonical JSON): two records with the same digest ran the
    same building and arrival rates. Fields added after the first records (boarding time, random
    faults) enter it only when set, so a default building keeps the digest it always had."""
    data = config.model_dump(mode="json")
    for name in _LATER_FIELDS:
        if getattr(config, name) == BuildingConfig.model_fields[name].default:
            del data[name]
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def one_line(err: ValidationError, names: dict[str, str] | None = None) -> str:
    """The first problem of a pydantic error as `field: what is wrong`; the one error format of
    every config (building, training). `names` renames top-level fields (say, to their flag)."""
    first = err.errors()[0]
    loc = [str(p) for p in first["loc"]]
    if loc and names and loc[0] in names:
        loc[0] = names[loc[0]]
    where = ".".join(loc) or "config"
    msg = first["msg"]
    if first["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
        msg = "unknown field"
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    return f"{where}: {msg}"


def make_config(data: dict) -> BuildingConfig:
    """Build a config from a plain dict; raise ConfigError naming the first bad field."""
    try:
        return BuildingConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(one_line(err)) from None


def load_config(path: str | Path) -> BuildingConfig:
    """Read a TOML file with the fields of BuildingConfig at top level, `[traffic]` as a table."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as err:
        raise ConfigError(f"{p}: cannot read config ({err.strerror})") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: malformed TOML ({err})") from None
    try:
        return BuildingConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{p}: {one_line(err)}") from None
