"""The snapshot every dispatcher, the shield and the wire see (contract: never the passenger list)."""

from __future__ import annotations

from dataclasses import dataclass, fields, make_dataclass
from types import FunctionType

UP, IDLE, DOWN = 1, 0, -1


@dataclass(frozen=True, slots=True)
class CarState:
    position: float  # floors, a multiple of the car's speed
    direction: int  # UP, DOWN or IDLE
    doors_open: bool  # stopped at a floor this step (exchanging or dwelling)
    load: int  # riders aboard
    car_calls: tuple[bool, ...]  # per floor: a rider aboard wants off there
    # sim/faults.py CAR_MODES. Only a "normal" car follows the controller's target; the building
    # overrides the command for any other (docs/model.md, "Service modes and faults").
    mode: str = "normal"

    @property
    def in_service(self) -> bool:
        """In normal service: the group (dispatcher, shield) may count on it."""
        return self.mode == "normal"

    @property
    def floor(self) -> int:
        """Nearest floor (the floor the car is at, when it is at one)."""
        return int(self.position + 0.5)

    @property
    def at_floor(self) -> bool:
        return self.position == int(self.position)


@dataclass(frozen=True, slots=True)
class BuildingState:
    step: int  # decisions made so far; the next step's index
    time_s: float  # building clock, seconds since the episode began
    step_s: float
    n_floors: int
    capacity: int
    cars: tuple[CarState, ...]
    hall_up: tuple[bool, ...]  # per floor: the up button is lit
    hall_down: tuple[bool, ...]
    wait_up: tuple[float, ...]  # per floor: seconds the oldest up-going passenger has waited (0 if none)
    wait_down: tuple[float, ...]
    waiting: tuple[int, ...]  # per floor: passengers waiting (cameras / destination kiosks)
    # Cumulative hall registrations per floor and direction, as destination kiosks count them.
    # Lets a controller estimate the traffic pattern from the snapshot stream alone.
    registered_up: tuple[int, ...]
    registered_down: tuple[int, ...]
    # A fire recall's designated floor while Phase I is on (hall calls refused, every car it can
    # move sent there), else -1.
    recall_floor: int = -1

    @property
    def fire_recall(self) -> bool:
        return self.recall_floor >= 0

    def cars_in_service(self) -> int:
        return sum(1 for c in self.cars if c.mode == "normal")

    @property
    def n_elevators(self) -> int:
        return len(self.cars)

    def hall_calls(self) -> list[tuple[int, int, float]]:
        """Every lit hall call as (floor, direction, oldest wait s), oldest first."""
        calls = [(f, UP, self.wait_up[f]) for f in range(self.n_floors) if self.hall_up[f]]
        calls += [(f, DOWN, self.wait_down[f]) for f in range(self.n_floors) if self.hall_down[f]]
        calls.sort(key=lambda c: (-c[2], c[0], -c[1]))
        return calls


def _scratch(cls: type, name: str) -> type:
    """A mutable look-alike of a frozen snapshot class: the same fields in the same order and the
    same methods and properties, but about 4x cheaper to build (a frozen dataclass sets each field
    through object.__setattr__). Only for hot loops that read a snapshot at once and keep none:
    the shield's forward model builds one per simulated step. Everything else gets the contract types."""
    namespace = {k: v for k, v in vars(cls).items()
                 if not k.startswith("__") and isinstance(v, (property, FunctionType))}
    namespace["__module__"] = __name__
    return make_dataclass(name, [(f.name, f.type) for f in fields(cls)], namespace=namespace,
                          slots=True)


ScratchCarState = _scratch(CarState, "ScratchCarState")
ScratchBuildingState = _scratch(BuildingState, "ScratchBuildingState")
