"""`liftshield bench shield`: the cost of `Shield.filter` per decision (default building, or
`--n-floors F --n-elevators E`).

Each policy drives whole episodes through the shield; every `filter` call is timed, and so is
every forward simulation (the backup window) inside it. Figures: the whole filter, the cheap rules
alone (the filter minus its forward simulations) and the forward simulation per run, as p50/p99,
plus how often the forward simulation ran. One core, wall-clock time.

On a shared machine other processes preempt the bench and the p99 then measures the scheduler:
`--repeat N` runs every row N times (decisions are deterministic, so run k is the same decision
each time) and keeps each decision's fastest time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ..errors import UsageError
from ..policies import make_policy
from ..shield import Shield, ShieldConfig
from ..sim.building import Building
from ..sim.config import PATTERNS, BuildingConfig


def _pcts(values: list[float]) -> str:
    if not values:
        return "     -          -"
    a = np.array(values) * 1e6
    return f"{np.percentile(a, 50):7.1f} µs {np.percentile(a, 99):8.1f} µs"


def measure(config: BuildingConfig, policy: str, traffic: str, episodes: int,
            settings: ShieldConfig | None = None) -> dict:
    make = make_policy(policy, config)
    shield = Shield(config, settings)
    forward_times: list[float] = []
    check = shield.forward.check

    def timed_check(*args, **kwargs):
        t0 = time.perf_counter()
        out = check(*args, **kwargs)
        forward_times.append(time.perf_counter() - t0)
        return out

    shield.forward.check = timed_check  # instance attribute: this bench's shield only
    total, cheap, with_forward, twice = [], [], 0, 0
    for seed in range(episodes):
        building = Building(config, traffic)
        state = building.reset(seed)
        dispatcher = make()
        dispatcher.reset(seed)
        shield.reset()
        for _ in range(config.episode_steps):
            proposed = dispatcher.decide(state)
            n_before = len(forward_times)
            t0 = time.perf_counter()
            decision = shield.filter(state, proposed)
            dt = time.perf_counter() - t0
            spent = sum(forward_times[n_before:])
            total.append(dt)
            cheap.append(dt - spent)
            with_forward += len(forward_times) > n_before
            twice += len(forward_times) > n_before + 1  # the proposal failed: nearest-car checked too
            building.step(decision.targets)
            state = building.state()
    return {"policy": policy, "traffic": traffic, "decisions": len(total), "total": total,
            "cheap": cheap, "forward": forward_times, "with_forward": with_forward,
            "twice": twice}


def measure_best(config: BuildingConfig, policy: str, traffic: str, episodes: int, repeat: int,
                 settings: ShieldConfig | None = None) -> dict:
    """`measure` `repeat` times; per decision (and per forward run) the fastest time."""
    runs = [measure(config, policy, traffic, episodes, settings) for _ in range(repeat)]
    best = dict(runs[0])
    for key in ("total", "cheap", "forward"):
        best[key] = [min(times) for times in zip(*(r[key] for r in runs))]
    return best


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="liftshield bench shield")
    p.add_argument("--policy", default="etd,adversarial,random", help="comma list of policies")
    p.add_argument("--traffic", default="morning_rush,evening_rush")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--repeat", type=int, default=1,
                   help="run each row N times, keep each decision's fastest time (shared machines)")
    p.add_argument("--n-floors", type=int, default=None, help="the shape (default: the default building's)")
    p.add_argument("--n-elevators", type=int, default=None)
    p.add_argument("--window-plan", choices=("auto", "nearest"), default="auto",
                   help="what the backup window predicts fallback mode with (ShieldConfig.window_plan): "
                        "auto, the plan that runs (ETD at 20 x 5); nearest, nearest-car (session 24)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    if args.repeat < 1:
        raise UsageError(f"--repeat must be at least 1, got {args.repeat}")
    traffic = [t.strip() for t in args.traffic.split(",") if t.strip()]
    for t in traffic:
        if t not in PATTERNS:
            raise UsageError(f"--traffic: unknown pattern {t!r} (known: {', '.join(PATTERNS)})")
    config = BuildingConfig().with_shape(args.n_floors, args.n_elevators)  # ConfigError names a bad shape
    settings = ShieldConfig(window_plan=args.window_plan)
    which = "default building" if config == BuildingConfig() else "building"
    print(f"Shield.filter per decision, {which} ({config.n_floors} floors, "
          f"{config.n_elevators} cars), {args.episodes} episodes each"
          + (f", fastest of {args.repeat} runs per decision" if args.repeat > 1 else "")
          + f", window plan {args.window_plan}; p50 / p99")
    print(f"{'policy':<12} {'traffic':<13} {'filter (all)':>22} {'cheap rules':>22} "
          f"{'forward sim, per run':>22} {'runs/decision':>14}")
    everything: list[float] = []
    twice = 0
    for policy in [q.strip() for q in args.policy.split(",") if q.strip()]:
        for t in traffic:
            r = measure_best(config, policy, t, args.episodes, args.repeat, settings)
            everything += r["total"]
            twice += r["twice"]
            share = r["with_forward"] / r["decisions"]
            print(f"{policy:<12} {t:<13} {_pcts(r['total']):>22} {_pcts(r['cheap']):>22} "
                  f"{_pcts(r['forward']):>22} {share:>13.1%}")
    a = np.array(everything) * 1e3
    print(f"all decisions: p50 {np.percentile(a, 50):.3f} ms, p99 {np.percentile(a, 99):.3f} ms "
          f"(target p99 < 1 ms on the default building), max {a.max():.2f} ms; two forward runs in {twice / len(a):.1%} "
          f"of decisions")
    return 0
