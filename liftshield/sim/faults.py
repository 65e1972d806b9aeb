"""Car service modes, faults and fire recall: what takes a car (or the whole group) away from the
dispatcher, and when (docs/model.md, "Service modes and faults").

A car's mode is one of CAR_MODES. Only a car in `normal` service follows the controller's target;
every other mode is the building's own (the command for that car is overridden):

  out_of_service  taken out of service: answers its riders' car calls (no hall calls), then parks
                  at that floor with its doors closed
  independent     independent (attendant) service: the same for its riders, then parks with its
                  doors open; boards nobody from the hall
  inspection      inspection: stops at the next floor in its way, every rider gets out there
                  (`evacuated` where that is not their floor), doors closed
  stuck           stuck where it is (between floors or at a floor), doors closed; its riders stay
                  aboard, counted as riding, until the repair
  door_hold       door obstruction: goes to the next floor in its way and holds its doors open
                  there until the repair (riders for the floor alight, nobody boards: the car
                  cannot leave); a fire recall nudges the doors closed and takes it
  fire_recall     fire recall Phase I: straight to the designated floor, no stops, every rider
                  gets out there, doors held open

Faults come from a scenario file (`FaultSchedule`, JSON: kinds, times and cars) or from random
failure and repair rates in the config (`FaultRates`); both are a function of the seed alone, never
of the controller's actions, like the arrivals.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from . import limits as L

NORMAL, OUT_OF_SERVICE, INDEPENDENT, INSPECTION, STUCK, DOOR_HOLD, FIRE_RECALL = (
    "normal", "out_of_service", "independent", "inspection", "stuck", "door_hold", "fire_recall")
CAR_MODES = (NORMAL, OUT_OF_SERVICE, INDEPENDENT, INSPECTION, STUCK, DOOR_HOLD, FIRE_RECALL)
CAR_FAULTS = (OUT_OF_SERVICE, INDEPENDENT, INSPECTION, STUCK, DOOR_HOLD)
# A fire recall takes every car it can move; these stay where they are (a stuck car cannot move, a
# car on inspection is under a technician's control) and join the recall when their fault ends.
RECALL_EXEMPT = (STUCK, INSPECTION)
FaultKind = Literal["out_of_service", "independent", "inspection", "stuck", "door_hold", "fire_recall"]

MAX_FAULT_EVENTS = 1000  # events in one scenario file
MAX_FAULT_FILE_BYTES = 256 * 1024
MAX_REPAIR_S = 3600.0  # a drawn repair never takes longer than an hour
FAULT_STREAM = 0xFA17  # the random faults' stream: default_rng([seed, FAULT_STREAM, 0])


class FaultError(ValueError):
    """A fault scenario problem, phrased as one line (the CLI exits 2)."""


class FaultEvent(BaseModel):
    """One fault: `kind` from `start_s` for `duration_s` (None: until the run ends)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: FaultKind
    start_s: float = Field(ge=0, le=L.MAX_TIME_S, allow_inf_nan=False)
    duration_s: float | None = Field(None, gt=0, le=L.MAX_TIME_S, allow_inf_nan=False)
    car: int | None = Field(None, ge=0, lt=L.MAX_CARS)  # required for a car fault, none for a recall
    floor: int = Field(0, ge=0, lt=L.MAX_FLOORS)  # fire recall: the designated floor

    @model_validator(mode="after")
    def _check(self) -> "FaultEvent":
        if self.kind == FIRE_RECALL and self.car is not None:
            raise ValueError("a fire_recall takes every car: give no car")
        if self.kind != FIRE_RECALL and self.car is None:
            raise ValueError(f"a {self.kind} fault needs a car")
        return self

    def steps(self, step_s: float) -> tuple[int, int | None]:
        """(first step, first step after it) for a building with this step length."""
        start = math.floor(self.start_s / step_s + 1e-9)
        if self.duration_s is None:
            return start, None
        return start, start + max(1, math.ceil(self.duration_s / step_s - 1e-9))


class FaultSchedule(BaseModel):
    """A scenario: `{"events": [{"kind": "stuck", "car": 1, "start_s": 120, "duration_s": 90}, ...]}`."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    events: tuple[FaultEvent, ...] = Field((), max_length=MAX_FAULT_EVENTS)

    def check(self, n_floors: int, n_elevators: int, step_s: float) -> "FaultSchedule":
        """Refuse what does not fit the building: a car or floor outside it, or two faults of
        one car (or two recalls) at once. Returns self."""
        spans: dict[object, list[tuple[int, float, int]]] = {}
        for i, e in enumerate(self.events):
            if e.car is not None and e.car >= n_elevators:
                raise FaultError(f"events.{i}.car: car {e.car} does not exist ({n_elevators} cars)")
            if e.floor >= n_floors:
                raise FaultError(f"events.{i}.floor: floor {e.floor} does not exist ({n_floors} floors)")
            a, b = e.steps(step_s)
            spans.setdefault(e.car, []).append((a, math.inf if b is None else b, i))
        for who, s in spans.items():
            s.sort()
            for (a1, b1, i1), (a2, _b2, i2) in zip(s, s[1:]):
                if a2 < b1:
                    what = "fire recalls" if who is None else f"faults of car {who}"
                    raise FaultError(f"events.{i2}: overlaps events.{i1} (two {what} at once)")
        return self


class FaultRates(BaseModel):
    """Random faults: each car fails at `per_car_hour` (a Poisson process while it is in normal
    service), with a kind drawn uniformly from `kinds`, and is repaired after an exponential time
    of mean `mean_repair_s`. 0 (the default) draws none."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    per_car_hour: float = Field(0.0, ge=0, le=3600, allow_inf_nan=False)
    mean_repair_s: float = Field(120.0, gt=0, le=MAX_REPAIR_S, allow_inf_nan=False)
    kinds: tuple[Literal["out_of_service", "independent", "inspection", "stuck", "door_hold"], ...] = \
        Field((STUCK, OUT_OF_SERVICE, DOOR_HOLD), min_length=1, max_length=len(CAR_FAULTS))


# `liftshield eval --faults random` with no rates in the config: one failure per car every 10
# minutes on average, repaired in 2 minutes on average.
DEFAULT_RANDOM = FaultRates(per_car_hour=6.0, mean_repair_s=120.0)


def random_schedule(rates: FaultRates, n_elevators: int, step_s: float, steps: int,
                    seed: int) -> FaultSchedule:
    """Faults starting within `steps` steps, drawn from the seed alone (its own stream, so the
    arrivals of the seed are the same with and without faults). Repairs may run past the end."""
    if rates.per_car_hour <= 0 or steps <= 0:
        return FaultSchedule()
    rng = np.random.default_rng([seed, FAULT_STREAM, 0])
    horizon = steps * step_s
    mean_gap = 3600.0 / rates.per_car_hour
    events = []
    for car in range(n_elevators):
        t = 0.0
        while True:
            t += float(rng.exponential(mean_gap))
            if t >= horizon or len(events) >= MAX_FAULT_EVENTS:
                break
            kind = rates.kinds[int(rng.integers(len(rates.kinds)))]
            repair = min(MAX_REPAIR_S, max(step_s, float(rng.exponential(rates.mean_repair_s))))
            start = math.floor(t / step_s) * step_s
            events.append(FaultEvent(kind=kind, car=car, start_s=start, duration_s=repair))
            t = start + math.ceil(repair / step_s) * step_s  # the next failure after the repair
    events.sort(key=lambda e: (e.start_s, e.car))
    return FaultSchedule(events=tuple(events))


def load_faults(path: str | Path) -> FaultSchedule:
    """Read a scenario file (JSON), bounded before parsing; FaultError names what is wrong."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_FAULT_FILE_BYTES:
            raise FaultError(f"{p}: {size} bytes, a fault scenario holds at most {MAX_FAULT_FILE_BYTES}")
        raw = p.read_bytes()
    except OSError as err:
        raise FaultError(f"{p}: cannot read fault scenario ({err.strerror})") from None
    try:
        data = json.loads(raw)
    except OSError as err:
        raise FaultError(f"{p}: cannot read fault scenario ({err.strerror})") from None
    except (ValueError, RecursionError) as err:
        raise FaultError(f"{p}: not JSON ({err.__class__.__name__}: {str(err)[:80]})") from None
    try:
        return FaultSchedule.model_validate(data)
    except ValidationError as err:
        from .config import one_line
        raise FaultError(f"{p}: {one_line(err)}") from None


class FaultPlan:
    """A schedule as per-step mode changes for one building: `at(step)` -> events starting and
    ending at that step (ends first, so a repair and a new fault in one step both apply)."""

    def __init__(self, schedule: FaultSchedule, step_s: float):
        self.starts: dict[int, list[FaultEvent]] = {}
        self.ends: dict[int, list[FaultEvent]] = {}
        for e in schedule.events:
            a, b = e.steps(step_s)
            self.starts.setdefault(a, []).append(e)
            if b is not None:
                self.ends.setdefault(b, []).append(e)
        self.empty = not schedule.events

    def at(self, step: int) -> tuple[list[FaultEvent], list[FaultEvent]]:
        return self.ends.get(step, []), self.starts.get(step, [])


def fault_setup(value: str | None, config):
    """(config, scenario, description) for a `--faults` flag: a scenario file, or `random` (the
    config's rates, else DEFAULT_RANDOM's). Without the flag, the config's own rates (if any)."""
    from .config import BuildingConfig
    if value is None:
        if config.faults.per_car_hour > 0:
            return config, None, f"random: {config.faults.per_car_hour:g} per car-hour (config)"
        return config, None, ""
    if value == "random":
        if config.faults.per_car_hour <= 0:
            data = config.model_dump()
            data["faults"] = DEFAULT_RANDOM.model_dump()
            config = BuildingConfig.model_validate(data)
        f = config.faults
        return config, None, (f"random: {f.per_car_hour:g} failures per car-hour, mean repair "
                              f"{f.mean_repair_s:g} s, kinds {', '.join(f.kinds)}")
    schedule = load_faults(value).check(config.n_floors, config.n_elevators, config.step_s)
    return config, schedule, f"scenario {value} ({len(schedule.events)} events)"
