"""Passenger arrivals: a function of the seed alone (common random numbers across policies).

Each step draws a Poisson number of arrivals with the pattern's rate, then an (origin, destination)
pair per arrival by the pattern's split. Arrivals are generated in chunks of CHUNK steps, each chunk
from its own child of the seed, so any step's arrivals are fixed whatever the controller does and
however long the run.
"""

from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import numpy as np

from .config import PATTERNS, BuildingConfig, ConfigError

CHUNK = 300
Arrival = tuple[int, int]  # (origin, destination)


def _pairs(rng: np.random.Generator, pattern: str, n: int, n_floors: int) -> list[Arrival]:
    """Draw n (origin, destination) pairs, origin != destination, by the pattern's split."""
    u = rng.random(n)
    upper = rng.integers(1, n_floors, size=n)
    o_any = rng.integers(0, n_floors, size=n)
    d_off = rng.integers(1, n_floors, size=n)  # destination = origin + offset (mod n) is never origin
    d_any = (o_any + d_off) % n_floors
    if pattern == "morning_rush":  # 70% lobby -> upper floor, 30% uniform pairs
        lobby_up = u < 0.7
        origin = np.where(lobby_up, 0, o_any)
        dest = np.where(lobby_up, upper, d_any)
    elif pattern == "evening_rush":  # mirror: 70% upper floor -> lobby
        down = u < 0.7
        origin = np.where(down, upper, o_any)
        dest = np.where(down, 0, d_any)
    elif pattern == "lunch_time":  # 40% to lobby, 40% from lobby, 20% uniform
        to_lobby, from_lobby = u < 0.4, (u >= 0.4) & (u < 0.8)
        origin = np.where(to_lobby, upper, np.where(from_lobby, 0, o_any))
        dest = np.where(to_lobby, 0, np.where(from_lobby, upper, d_any))
    elif pattern == "quiet":
        origin, dest = o_any, d_any
    else:
        raise ConfigError(f"traffic: unknown pattern {pattern!r} (known: {', '.join(PATTERNS)})")
    return list(zip(origin.tolist(), dest.tolist()))


class Traffic:
    """Arrivals per step for one seed: a named pattern, the day profile, or a replayed log."""

    def __init__(self, config: BuildingConfig, pattern: str, seed: int,
                 log: dict[int, list[Arrival]] | None = None):
        if log is None and pattern != "day" and pattern not in PATTERNS:
            raise ConfigError(f"traffic: unknown pattern {pattern!r} "
                              f"(known: {', '.join(PATTERNS)}, day)")
        self.config = config
        self.pattern = pattern
        self.seed = seed
        self._log = log
        self._chunks: dict[int, list[list[Arrival]]] = {}
        self.closed_at: int | None = None  # set by close(): no arrivals from that step on
        phases = config.traffic.day
        self._day_len = sum(p.steps for p in phases)

    def pattern_at(self, step: int) -> str:
        """The pattern in force at a step (for the day profile, the phase; cycles after a day)."""
        if self.pattern != "day":
            return self.pattern
        t = step % self._day_len
        for phase in self.config.traffic.day:
            if t < phase.steps:
                return phase.pattern
            t -= phase.steps
        raise AssertionError("unreachable")

    def close(self, step: int) -> None:
        """No arrivals from `step` on: the drain after an episode's end (see sim/evaluate.py)."""
        self.closed_at = step

    def arrivals(self, step: int) -> list[Arrival]:
        if self.closed_at is not None and step >= self.closed_at:
            return []
        if self._log is not None:
            return self._log.get(step, [])
        k, i = divmod(step, CHUNK)
        chunk = self._chunks.get(k)
        if chunk is None:
            chunk = self._chunks[k] = self._make_chunk(k)
        return chunk[i]

    def _make_chunk(self, k: int) -> list[list[Arrival]]:
        rng = np.random.default_rng([self.seed, k])
        n_floors = self.config.n_floors
        pats = [self.pattern_at(s) for s in range(k * CHUNK, (k + 1) * CHUNK)]
        counts = rng.poisson([self.config.traffic.rate(p) for p in pats]).tolist()
        # One draw per pattern for the whole chunk, dealt out to the steps in order.
        pools = {p: iter(_pairs(rng, p, sum(n for q, n in zip(pats, counts) if q == p), n_floors))
                 for p in dict.fromkeys(pats)}
        return [[next(pools[p]) for _ in range(n)] for p, n in zip(pats, counts)]


def load_arrival_log(path: str | Path, config: BuildingConfig) -> dict[int, list[Arrival]]:
    """Read a CSV arrival log (header time_s,origin,destination) into arrivals per step. Every
    row must lie inside the episode (time_s < episode_steps x step_s): a row past the end is
    refused with its line number, never dropped; a log with no rows is refused too."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a BOM (spreadsheet exports write one) is fine
    except OSError as err:
        raise ConfigError(f"{p}: cannot read arrival log ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{p}: arrival log is not UTF-8 text (byte {err.start})") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or [c.strip() for c in rows[0]] != ["time_s", "origin", "destination"]:
        raise ConfigError(f"{p}: arrival log must start with the header time_s,origin,destination")
    out: dict[int, list[Arrival]] = {}
    n = config.n_floors
    end_s = config.episode_steps * config.step_s
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        if len(row) != 3:
            raise ConfigError(f"{p}:{lineno}: expected 3 fields time_s,origin,destination, got {len(row)}")
        try:
            t, o, d = float(row[0]), int(row[1]), int(row[2])
        except ValueError:
            raise ConfigError(f"{p}:{lineno}: time_s must be a number, origin and destination integers") from None
        if not (t >= 0 and np.isfinite(t)):
            raise ConfigError(f"{p}:{lineno}: time_s {row[0]} must be a finite number >= 0")
        if not (0 <= o < n and 0 <= d < n):
            raise ConfigError(f"{p}:{lineno}: floors must lie in 0..{n - 1}, got {o} -> {d}")
        if o == d:
            raise ConfigError(f"{p}:{lineno}: origin and destination are both {o}")
        if t >= end_s:  # refused, never dropped: a log cut short would flatter every policy
            raise ConfigError(f"{p}:{lineno}: time_s {row[0].strip()} lies past the episode's end "
                              f"({end_s:g} s = episode_steps {config.episode_steps} x step_s "
                              f"{config.step_s:g}); set episode_steps in --config to cover the log")
        out.setdefault(int(t // config.step_s), []).append((o, d))
    if not out:
        raise ConfigError(f"{p}: arrival log has no arrivals")
    return out


def arrival_log_source(path: str | Path, log: dict[int, list[Arrival]], config: BuildingConfig) -> str:
    """Which log, by name and content digest, and what it holds."""
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]
    n = sum(len(v) for v in log.values())
    return (f"arrival log {path} (sha256 {digest}, {n} arrivals in steps {min(log)}..{max(log)}, "
            f"{min(log) * config.step_s:g}..{max(log) * config.step_s:g} s)")
