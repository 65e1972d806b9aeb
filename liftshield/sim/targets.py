"""What counts as a target floor: the one rule, used by the building, the env adapters, the
protocol's command check and the shield's validity rule.

A target is an integer in 0..n_floors-1: a Python int, a numpy integer (or 0-d integer array),
anything else with `__index__`. Never a bool (True is not floor 1), never a float, not even an
integral one like 3.0 (a float target is a bug in the caller; the wire format and the Gym and
PettingZoo action spaces are integer-only too), never a complex number, string or None.
"""

from __future__ import annotations

import operator

import numpy as np


def target_floor(x, n_floors: int) -> tuple[int | None, str]:
    """(floor, "") for a valid target, else (None, why it is not one). Never raises."""
    if isinstance(x, (bool, np.bool_)) or (isinstance(x, np.ndarray) and x.dtype == np.bool_):
        return None, f"target {x!r} is a bool, not a floor number"
    if isinstance(x, (float, np.floating)):  # refused like any non-integer; said precisely
        if not np.isfinite(x):
            return None, f"target {x} is not finite"
        if not float(x).is_integer():
            return None, f"target {x} is not a whole floor"
        return None, f"target {x!r} is a float; floors are integers"
    try:
        f = operator.index(x)
    except Exception:  # noqa: BLE001 - anything that is not an integer is refused, never propagated
        return None, f"target {_show(x)} of type {type(x).__name__} is not an integer floor"
    if not 0 <= f < n_floors:
        return None, f"target {f} is outside 0..{n_floors - 1}"
    return f, ""


class Command(list):
    """One step's targets (a list, one floor per car) plus the cars that run express this step:
    an express car (hall-call bypass, a standard lift feature) stops only for its riders' floors
    and at its target, and boards nobody before its target. The shield sends cars committed to a
    call this way (docs/shield.md). `deliver`: express cars that board nobody this step, not even at
    their target (a committed car delivering its riders before it heads for its call: a rider boarded
    there could take it further away). `ways`: car -> direction (+1 up, -1 down) an express car
    serves at its target, and only that one (the committed call's, or the way it goes on from a
    stop on its sweep; without it a car arriving upward boards the up queue first). A plain list
    is a command with no express car."""

    __slots__ = ("express", "deliver", "ways")

    def __init__(self, targets=(), express=(), deliver=(), ways=None):
        super().__init__(targets)
        self.express = frozenset(express)
        self.deliver = frozenset(deliver) & self.express
        self.ways = {i: d for i, d in (ways or {}).items() if i in self.express and d in (1, -1)}


def express_cars(targets) -> frozenset:
    """The cars a command runs express (none for a plain sequence)."""
    return getattr(targets, "express", None) or frozenset()


def deliver_cars(targets) -> frozenset:
    """The express cars a command lets board nobody this step."""
    return getattr(targets, "deliver", None) or frozenset()


def express_ways(targets) -> dict:
    """car -> the direction an express car serves at its target (none given: the building's rule)."""
    return getattr(targets, "ways", None) or {}


def check_target(x, n_floors: int, who: str) -> int:
    """The floor, or ValueError naming `who` (say "car 2" or "elevator_2") and what is wrong."""
    f, why = target_floor(x, n_floors)
    if f is None:
        raise ValueError(f"{who}: {why}")
    return f


def _show(x) -> str:
    try:
        text = repr(x)
    except Exception:  # noqa: BLE001 - a hostile __repr__ must not break the message
        return "?"
    return text if len(text) <= 40 else text[:37] + "..."
