"""Live states as an arrival log (`time_s,origin,destination`, the CSV `liftshield eval
--arrivals` and `liftshield train --arrivals` read): one file per building and episode.

What is exact and what is drawn. The controller never sees a passenger: it sees the kiosks'
cumulative registrations per floor and direction. Their growth between two states gives every
arrival's step, origin and direction exactly. Destinations are not in the snapshot; each is drawn
(seeded, so a log is reproducible) from the destinations this building's riders have asked for
in that direction — the car-call buttons that light in a car just after it boards at a floor —
restricted to the floors beyond the origin, uniform while none has been seen. Pure apart from the
file it appends to; bounded: at most `max_rows` rows a file and `max_files` files, every row past
them counted as dropped.
"""

from __future__ import annotations

import random
from pathlib import Path

from ..sim.state import BuildingState

MAX_ROWS = 500_000  # a 10-floor building at morning rush makes ~800 an hour
MAX_FILES = 10_000


class ArrivalRecorder:
    def __init__(self, directory: Path, building_id: str, run_id: str,
                 max_rows: int = MAX_ROWS, max_files: int = MAX_FILES):
        self.dir = Path(directory) / building_id
        self.run_id, self.max_rows, self.max_files = run_id[:16], max_rows, max_files
        self.rows = self.dropped = self.files = 0
        self.path: Path | None = None
        self._file = None
        self._last: BuildingState | None = None
        self._dest = {1: {}, -1: {}}  # direction -> floor -> car calls seen lighting
        self._rng = random.Random(0)
        self._in_file = 0

    def new_episode(self, episode: int, seed: int) -> None:
        self.close()
        self._last = None
        self._rng = random.Random(f"{self.run_id}-{episode}-{seed}")
        if self.files >= self.max_files:
            return
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / f"{self.run_id}-episode{episode}.csv"
        self._file = open(self.path, "w", encoding="utf-8")
        self._file.write("time_s,origin,destination\n")
        self.files += 1
        self._in_file = 0

    def update(self, state: BuildingState) -> int:
        """Record the arrivals between the previous state and this one; rows written."""
        last, self._last = self._last, state
        if last is None or state.step <= last.step:
            return 0
        self._learn(last, state)
        t = last.step * state.step_s  # arrivals join at the start of the step they arrive in
        rows = []
        for d, before, now in ((1, last.registered_up, state.registered_up),
                               (-1, last.registered_down, state.registered_down)):
            for f, (a, b) in enumerate(zip(before, now)):
                for _ in range(max(0, b - a)):
                    rows.append(f"{t:g},{f},{self._destination(f, d, state.n_floors)}\n")
        if self._file is None:
            self.dropped += len(rows)
            return 0
        room = max(0, self.max_rows - self._in_file)
        self.dropped += max(0, len(rows) - room)
        rows = rows[:room]
        if rows:
            self._file.write("".join(rows))
            self._file.flush()
            self._in_file += len(rows)
            self.rows += len(rows)
        return len(rows)

    def _learn(self, last: BuildingState, state: BuildingState) -> None:
        for before, car in zip(last.cars, state.cars):
            if car.load <= before.load:
                continue  # no one boarded: new calls are not destinations of boarders
            here = car.floor
            for g, (was, lit) in enumerate(zip(before.car_calls, car.car_calls)):
                if lit and not was and g != here:
                    seen = self._dest[1 if g > here else -1]
                    seen[g] = seen.get(g, 0) + 1

    def _destination(self, origin: int, d: int, n_floors: int) -> int:
        beyond = range(origin + 1, n_floors) if d == 1 else range(0, origin)
        weights = [self._dest[d].get(g, 0) for g in beyond]
        if not any(weights):
            return self._rng.choice(list(beyond))
        return self._rng.choices(list(beyond), weights)[0]

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
