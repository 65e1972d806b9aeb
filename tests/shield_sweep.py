"""The shield's broad sweep on fresh seeds: every adversary plus random x patterns x seeds, shield
on, standard rates. Counts the episodes with a violation (a wait over 120 s) and the worst wait.

    .venv/bin/python tests/shield_sweep.py --seed 1000 --seeds 40 --jobs 2
    .venv/bin/python tests/shield_sweep.py --policy decoy --traffic evening_rush --seed 1018 --seeds 1

Seeds 0..49 tuned the shield; use seeds from 1000 up for an honest rate (docs/shield.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from liftshield.errors import UsageError
from liftshield.falsify.case import MAX_RATE_SCALE, check_rate_scale
from liftshield.falsify.commands import shield_overrides
from liftshield.falsify.scenarios import scaled
from liftshield.policies import make_policy
from liftshield.shield import ShieldConfig, ShieldedDispatcher
from liftshield.shield.adversaries import ADVERSARIES
from liftshield.sim.building import Building
from liftshield.sim.config import PATTERNS, BuildingConfig
from liftshield.sim.evaluate import drain_building, run_episode
from liftshield.sim.metrics import passenger_rides, passenger_waits

POLICIES = [*ADVERSARIES, "random"]


LONG_RIDE_S = ShieldConfig().ride_guard_s  # a ride this long: rule 3 drives the car to its rider (carried away)


def _factory(name: str, config: BuildingConfig):
    return make_policy(name if name in ("random", "etd", "nearest", "scan") or name.endswith(".onnx")
                       else f"adversarial:{name}", config)


def drained_episode(config: BuildingConfig, pattern: str, seed: int, dispatcher, drain_steps: int):
    """The episode, then (drain_steps > 0) sim.evaluate's drain, at most drain_steps more steps:
    every wait complete (one still waiting after the drain counts with its wait so far).
    -> (waits in s, building)."""
    b = Building(config, pattern)
    state = b.reset(seed)
    dispatcher.reset(seed)
    for _ in range(config.episode_steps):
        b.step(dispatcher.decide(state))
        state = b.state()
    drain_building(b, dispatcher.decide, drain_steps * config.step_s)
    return list(passenger_waits(b)), b


def shape_config(shape: tuple[int, int], rate_scale: float = 1.0) -> BuildingConfig:
    """The shape at the default building's per-step rates, times `rate_scale` (the envelope
    search: at which load does the promise hold)."""
    config = BuildingConfig().with_shape(*shape)
    return config if rate_scale == 1.0 else scaled(config, rate_scale)


def one(job: tuple) -> tuple[str, str, int, int, float]:
    name, pattern, seed, overrides, shape, drain, rate_scale = job
    config = shape_config(shape, rate_scale)
    dispatcher = ShieldedDispatcher(_factory(name, config)(), config, ShieldConfig(**overrides))
    if not drain:
        m, _b = run_episode(config, pattern, seed, dispatcher)
        return name, pattern, seed, m.violations, m.max_wait_s
    waits, _b = drained_episode(config, pattern, seed, dispatcher, drain)
    limit = dispatcher.shield.promise.max_wait_s
    return name, pattern, seed, sum(w > limit for w in waits), max(waits, default=0.0)


def compare(job: tuple) -> tuple:
    """One episode of a policy unshielded and shielded: the censored eval metrics (avg wait,
    served) and the drained worst wait of each, plus the shield's interventions (also by rule)
    and fallback steps, and the drained rides of LONG_RIDE_S or more (riders carried away)."""
    name, pattern, seed, overrides, shape, drain, rate_scale = job
    config = shape_config(shape, rate_scale)
    make = _factory(name, config)
    off, _b = run_episode(config, pattern, seed, make())
    shielded = ShieldedDispatcher(make(), config, ShieldConfig(**overrides))
    on, _b = run_episode(config, pattern, seed, shielded)
    w_off, b_off = drained_episode(config, pattern, seed, make(), drain)
    w_on, b_on = drained_episode(config, pattern, seed, ShieldedDispatcher(make(), config, ShieldConfig(**overrides)), drain)
    r_off, r_on = passenger_rides(b_off), passenger_rides(b_on)
    return (pattern, seed, off.avg_wait_s, on.avg_wait_s, off.served, on.served, on.interventions,
            on.fallback_steps, max(w_off, default=0.0), max(w_on, default=0.0),
            sum(w > 120 for w in w_off), sum(w > 120 for w in w_on), dict(shielded.by_rule),
            int((r_off >= LONG_RIDE_S).sum()), int((r_on >= LONG_RIDE_S).sum()),
            float(r_off.max(initial=0.0)), float(r_on.max(initial=0.0)))


def _paired_se(diffs: list[float]) -> float:
    """The standard error of the mean of per-seed differences (shielded minus unshielded)."""
    n = len(diffs)
    if n < 2:
        return 0.0
    mean = sum(diffs) / n
    return (sum((x - mean) ** 2 for x in diffs) / (n - 1) / n) ** 0.5


def main_compare(a, overrides, patterns) -> int:
    shape = (a.n_floors, a.n_elevators)
    jobs = [(a.compare, t, s, overrides, shape, a.drain or 300, a.rate_scale) for t in patterns
            for s in range(a.seed, a.seed + a.seeds)]
    with ProcessPoolExecutor(a.jobs) as pool:
        results = list(pool.map(compare, jobs, chunksize=4))
    print(f"{a.compare} unshielded -> shielded, {shape[0]}x{shape[1]} at {a.rate_scale:g} x the rates, seeds {a.seed}..{a.seed + a.seeds - 1}"
          f" (avg wait and served as liftshield eval; worst wait and >120 s drained)")
    for t in patterns:
        rows = [r for r in results if r[0] == t]
        n = len(rows)
        aw0, aw1 = sum(r[2] for r in rows) / n, sum(r[3] for r in rows) / n
        sv0, sv1 = sum(r[4] for r in rows) / n, sum(r[5] for r in rows) / n
        # The changes' standard errors over the seeds (paired: each seed's shielded minus
        # unshielded): how far another seed set of this size may move them.
        se = _paired_se([r[3] - r[2] for r in rows])
        sv_se = _paired_se([r[5] - r[4] for r in rows])
        print(f"{t:13s} avg wait {aw0:7.3f} -> {aw1:7.3f} s ({100 * (aw1 - aw0) / aw0:+.2f}%"
              f" ± {100 * se / aw0:.2f})  served"
              f" {sv0:6.2f} -> {sv1:6.2f} ({sv1 - sv0:+.2f} ± {sv_se:.2f})  interv/ep {sum(r[6] for r in rows) / n:5.1f}  fallback"
              f" {sum(r[7] for r in rows) / (n * BuildingConfig().episode_steps):5.1%}  worst"
              f" {max(r[8] for r in rows):4.0f} -> {max(r[9] for r in rows):4.0f} s  >120 s"
              f" {sum(r[10] for r in rows)} -> {sum(r[11] for r in rows)}")
        rules = sorted({k for r in rows for k in r[12]})
        print(f"{'':13s} interv/ep by rule: " + ", ".join(
            f"{k} {sum(r[12].get(k, 0) for r in rows) / n:.1f}" for k in rules))
        print(f"{'':13s} rides of {LONG_RIDE_S:.0f} s or more {sum(r[13] for r in rows)} -> {sum(r[14] for r in rows)}"
              f"  (longest {max(r[15] for r in rows):.0f} -> {max(r[16] for r in rows):.0f} s)")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default=",".join(POLICIES), help="comma list (default: all adversaries, random)")
    p.add_argument("--traffic", default=",".join(PATTERNS))
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--seeds", type=int, default=40)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a ShieldConfig field (repeatable), e.g. --set hold_steps=4")
    p.add_argument("--top", type=int, default=5, help="list this many worst episodes")
    p.add_argument("--compare", metavar="POLICY",
                   help="instead: this policy unshielded vs shielded (avg wait, served, worst wait)")
    p.add_argument("--n-floors", type=int, default=10)
    p.add_argument("--n-elevators", type=int, default=3)
    p.add_argument("--drain", type=int, default=0, metavar="STEPS",
                   help="follow each episode up to STEPS more steps with no arrivals until its "
                        "passengers have boarded (uncensored waits; violations against the promise)")
    p.add_argument("--rate-scale", type=float, default=1.0, metavar="X",
                   help="every pattern's arrival rate times X (default 1: the default building's rates)")
    a = p.parse_args(argv)
    if not check_rate_scale(a.rate_scale):
        p.error(f"--rate-scale: must lie in (0, {MAX_RATE_SCALE:g}], got {a.rate_scale:g}")
    policies, patterns = a.policy.split(","), a.traffic.split(",")
    try:
        overrides = shield_overrides(a.set)
    except UsageError as err:
        p.error(str(err))
    if a.compare:
        return main_compare(a, overrides, patterns)
    shape = (a.n_floors, a.n_elevators)
    promise = ShieldedDispatcher(None, shape_config(shape, a.rate_scale), ShieldConfig(**overrides)).shield.promise
    print(promise.summary() + f"  [rates x {a.rate_scale:g}]" + (f"  [drain {a.drain} steps]" if a.drain else "  [no drain: censored at the end]"))
    jobs = [(n, t, s, overrides, shape, a.drain, a.rate_scale) for t in patterns for n in policies for s in range(a.seed, a.seed + a.seeds)]
    t0 = time.time()
    with ProcessPoolExecutor(a.jobs) as pool:
        results = list(pool.map(one, jobs, chunksize=4))
    bad = [r for r in results if r[3]]
    for t in patterns:
        rows = [r for r in results if r[1] == t]
        nb = sum(1 for r in rows if r[3])
        print(f"{t:13s} {len(rows):4d} episodes  {nb:3d} with a violation  "
              f"{sum(r[3] for r in rows):3d} passengers  worst {max(r[4] for r in rows):5.0f} s")
    print(f"{'all':13s} {len(results):4d} episodes  {len(bad):3d} with a violation  "
          f"{sum(r[3] for r in results):3d} passengers  worst {max(r[4] for r in results):5.0f} s"
          f"  ({time.time() - t0:.0f} s wall)")
    print("  worst per policy: " + ", ".join(
        f"{n} {max(r[4] for r in results if r[0] == n):.0f} s" for n in policies))
    for name, t, s, v, w in bad:
        print(f"  violation: {name} {t} seed {s}: {v} passenger(s), worst {w:.0f} s")
    top = sorted(results, key=lambda r: -r[4])[:a.top]
    print("  worst episodes: " + ", ".join(f"{n} {t} {s} {w:.0f} s" for n, t, s, _v, w in top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
