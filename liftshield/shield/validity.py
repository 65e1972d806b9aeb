"""Rule 1, validity: turn any proposal into one integer floor per car, saying what was wrong."""

from __future__ import annotations

from collections.abc import Mapping

from ..sim.targets import target_floor

Problem = tuple[int, object, str]  # (car, the value proposed for it, why it was refused)


def check_proposal(proposed, n_cars: int, n_floors: int) -> tuple[list[int | None], list[Problem]]:
    """Per car the proposed floor as an int, or None with a problem recorded. Never raises."""
    if proposed is None:
        return [None] * n_cars, [(i, None, "no proposal (missing or late)") for i in range(n_cars)]
    if isinstance(proposed, (str, bytes, Mapping)):
        return [None] * n_cars, [(i, None, f"proposal is a {type(proposed).__name__}, not a "
                                           "sequence of floors") for i in range(n_cars)]
    try:
        seq = list(proposed)
    except Exception:  # noqa: BLE001 - anything unreadable is refused, never propagated
        return [None] * n_cars, [(i, None, f"proposal of type {type(proposed).__name__} is not a "
                                           "sequence") for i in range(n_cars)]
    if len(seq) != n_cars:
        # A vector of the wrong length cannot be trusted car by car: refuse it whole.
        return [None] * n_cars, [(i, seq[i] if i < len(seq) else None,
                                  f"proposal holds {len(seq)} targets for {n_cars} cars")
                                 for i in range(n_cars)]
    out: list[int | None] = []
    problems: list[Problem] = []
    for i, x in enumerate(seq):
        floor, why = _floor(x, n_floors)
        out.append(floor)
        if why:
            problems.append((i, x, why))
    return out, problems


def _floor(x, n_floors: int) -> tuple[int | None, str]:
    return target_floor(x, n_floors)  # the one target rule, shared with the building
