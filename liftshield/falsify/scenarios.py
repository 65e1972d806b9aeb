"""Arrival scenarios the falsifier draws from, each a function of (building, parameters, seed).

The named patterns and the day profile use the simulator's own traffic; the others are arrival
logs generated here from the seed (Poisson counts per step, like the simulator's), so that they
keep the mean rate of the standard pattern they stand for: a burst moves arrivals in time, it
does not add load, and holds at most one car load (the promise is stated inside the load
envelope, not beyond it). Whether a counterexample's arrivals were inside what the building can
serve at all is checked per case (search.py: the fallback alone on the same arrivals).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..sim.config import PATTERNS, BuildingConfig, ConfigError, make_config
from ..sim.traffic import load_arrival_log

Log = dict[int, list[tuple[int, int]]]
REPLAY_LOG = Path(__file__).with_name("data") / "office_day.csv"
REPLAY_SHAPE = (20, 5)  # the building the shipped log was drawn for
REPLAY_SEED = 9_999_999

# Per scenario: its parameters (low, high, kind), as in shield.adversaries.FAMILIES.
SCENARIOS: dict[str, dict[str, tuple[float, float, str]]] = {
    "pattern": {"pattern": (0, len(PATTERNS) - 1, "int"), "scale": (0.7, 1.0, "float")},
    "day": {"scale": (0.7, 1.0, "float")},
    "bursts": {"pattern": (0, len(PATTERNS) - 1, "int"), "scale": (0.7, 1.0, "float"),
               "share": (0.1, 0.5, "float"), "size": (0.25, 1.0, "float"), "length": (1, 6, "int")},
    "second_entrance": {"floor": (0.1, 0.9, "float"), "share": (0.2, 0.5, "float"),
                        "evening": (0, 1, "int"), "scale": (0.7, 1.0, "float")},
    "interfloor": {"scale": (0.7, 1.0, "float")},
    "replay": {"offset": (0, 450, "int")},
}


def standard_config(n_floors: int = 10, n_elevators: int = 3) -> BuildingConfig:
    """The building of the given shape at the standard rates: the default building's rates, as
    `liftshield eval --n-floors F --n-elevators M` runs it (where issue 9 measured 20 x 5).
    Scaling them by cars alone overloads a taller building: at 20 x 5 and 5/3 x the rate, ETD
    unshielded has hundreds of waits over 120 s at morning rush, so no shield could keep it. When
    the shield states its own rates per building (its promise), follow those instead."""
    return BuildingConfig().with_shape(n_floors, n_elevators)


def scaled(config: BuildingConfig, scale: float) -> BuildingConfig:
    data = config.model_dump()
    data["traffic"] = {**data["traffic"], **{p: config.traffic.rate(p) * scale for p in PATTERNS}}
    return make_config(data)


def build(name: str, params: dict, config: BuildingConfig, seed: int,
          rate_scale: float = 1.0) -> tuple[BuildingConfig, str, Log | None]:
    """(building config with the scenario's rates, traffic pattern name, arrival log or None).
    `rate_scale` multiplies the rates of `config` first (the replayed log is thinned instead:
    each arrival kept with that probability, the same ones for a seed; a log cannot be
    thickened, so above 1 it is replayed as it is)."""
    if rate_scale != 1.0:
        config = scaled(config, rate_scale)
    if name not in SCENARIOS:
        raise ConfigError(f"scenario: unknown {name!r} (known: {', '.join(SCENARIOS)})")
    spec = SCENARIOS[name]
    if set(params) != set(spec):
        raise ConfigError(f"scenario {name}: parameters must be {sorted(spec)}, got {sorted(params)}")
    rng = np.random.default_rng([seed, 0x5CE])
    steps, nf = config.episode_steps, config.n_floors
    if name == "pattern":
        return scaled(config, params["scale"]), PATTERNS[params["pattern"]], None
    if name == "day":
        return scaled(config, params["scale"]), "day", None
    if name == "replay":
        log = replay_log(config, params["offset"])
        if rate_scale < 1.0:
            log = {t: kept for t, arr in log.items()
                   if (kept := [a for a, u in zip(arr, rng.random(len(arr))) if u < rate_scale])}
        return config, "quiet", log
    if name == "interfloor":  # uniform pairs at the rush rate
        rate = config.traffic.rate("morning_rush") * params["scale"]
        return config, "quiet", _log(rng, np.full(steps, rate), lambda n: _uniform(rng, n, nf))
    if name == "second_entrance":
        e = min(nf - 1, max(1, round(params["floor"] * (nf - 1))))
        pattern = "evening_rush" if params["evening"] else "morning_rush"
        rate = config.traffic.rate(pattern) * params["scale"]
        return config, "quiet", _log(rng, np.full(steps, rate),
                                     lambda n: _entrances(rng, n, nf, e, params["share"], params["evening"]))
    # bursts: a share of the pattern's arrivals moved into bursts at one floor each, of at most
    # one car load (`size` x capacity) over `length` steps: a meeting letting out, not a crowd
    # no building of this shape could clear in time (that would be outside the envelope)
    pattern = PATTERNS[params["pattern"]]
    rate = config.traffic.rate(pattern) * params["scale"]
    rates = np.full(steps, rate * (1 - params["share"]))
    log = _log(rng, rates, lambda n: _pattern_pairs(rng, pattern, n, nf))
    total = int(rng.poisson(rate * params["share"] * steps))
    size = max(1, round(params["size"] * config.capacity))
    length = params["length"]
    while total > 0:
        n, total = min(size, total), total - size
        start = int(rng.integers(0, max(1, steps - length)))
        floor = int(rng.integers(0, nf))
        for j in range(n):
            dest = int(rng.integers(0, nf - 1))
            log.setdefault(start + j % length, []).append((floor, dest + (dest >= floor)))
    return config, "quiet", log


def replay_log(config: BuildingConfig, offset: int) -> Log:
    """The shipped arrival log (the day profile at the standard rates drawn for 20 floors,
    REPLAY_SHAPE, seed 9_999_999: `python -m liftshield.falsify.scenarios` rewrites it), started
    `offset` steps in and wrapped round, folded onto the building's floors (pairs that fold onto
    one floor are dropped). Replayed as it is: the seed plays no part."""
    day = sum(p.steps for p in config.traffic.day)  # the log is one day long, longer than an episode
    src = load_arrival_log(REPLAY_LOG, BuildingConfig(n_floors=REPLAY_SHAPE[0], episode_steps=day))
    span = max(src) + 1 if src else 1
    nf, top = config.n_floors, REPLAY_SHAPE[0] - 1
    out: Log = {}
    for t in range(config.episode_steps):
        for o, d in src.get((t + offset) % span, []):
            o2, d2 = o * (nf - 1) // top, d * (nf - 1) // top
            if o2 != d2:
                out.setdefault(t, []).append((o2, d2))
    return out


def _log(rng, rates, pairs) -> Log:
    counts = rng.poisson(rates).tolist()
    drawn = iter(pairs(sum(counts)))
    return {t: [next(drawn) for _ in range(n)] for t, n in enumerate(counts) if n}


def _uniform(rng, n: int, nf: int) -> list[tuple[int, int]]:
    o = rng.integers(0, nf, size=n)
    d = (o + rng.integers(1, nf, size=n)) % nf
    return list(zip(o.tolist(), d.tolist()))


def _entrances(rng, n, nf, e, share, evening) -> list[tuple[int, int]]:
    """Rush traffic with two entrance floors: 70% between an entrance and another floor (`share`
    of those at floor e, the rest at the lobby), 30% uniform pairs."""
    out = []
    for u, v, w, pair in zip(rng.random(n), rng.random(n), rng.integers(0, nf - 1, size=n), _uniform(rng, n, nf)):
        if u >= 0.7:
            out.append(pair)
            continue
        ent = e if v < share else 0
        other = int(w) + (int(w) >= ent)
        out.append((other, ent) if evening else (ent, other))
    return out


def _pattern_pairs(rng, pattern, n, nf):
    from ..sim.traffic import _pairs

    return _pairs(rng, pattern, n, nf)


def write_log(log: Log, path: Path, step_s: float) -> None:
    lines = ["time_s,origin,destination"]
    for t in sorted(log):
        lines += [f"{t * step_s:g},{o},{d}" for o, d in log[t]]
    path.write_text("\n".join(lines) + "\n")


def _write_replay_log() -> None:
    from ..sim.traffic import Traffic

    c = standard_config(*REPLAY_SHAPE)
    traffic = Traffic(c, "day", REPLAY_SEED)
    steps = sum(p.steps for p in c.traffic.day)
    write_log({t: traffic.arrivals(t) for t in range(steps) if traffic.arrivals(t)}, REPLAY_LOG, c.step_s)


if __name__ == "__main__":
    _write_replay_log()
