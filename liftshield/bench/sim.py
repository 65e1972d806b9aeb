"""`liftshield bench sim`: simulator throughput on the default building, one core.

Figures: the bare step with a fixed action, the env step with observation encoding (what training
pays per step), and a full episode loop with each heuristic dispatcher deciding every step.
"""

from __future__ import annotations

import argparse
import time

from ..sim.building import Building
from ..sim.config import BuildingConfig
from ..sim.dispatch import HEURISTICS
from ..sim.env import LiftEnv


def _rate(fn, min_s: float) -> float:
    steps, start = 0, time.perf_counter()
    while True:
        steps += fn()
        elapsed = time.perf_counter() - start
        if elapsed >= min_s:
            return steps / elapsed


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="liftshield bench sim")
    p.add_argument("--seconds", type=float, default=3.0, help="time per figure")
    p.add_argument("--traffic", default="morning_rush")
    args = p.parse_args(argv)
    config = BuildingConfig()
    building = Building(config, args.traffic)
    env = LiftEnv(config, args.traffic)
    seed = iter(range(10**9))
    actions = [[0, 5, 9], [9, 0, 5], [5, 9, 0]]

    def bare() -> int:
        building.reset(next(seed))
        for t in range(config.episode_steps):
            building.step(actions[t % 3])
        return config.episode_steps

    def with_obs() -> int:
        env.reset(next(seed))
        for t in range(config.episode_steps):
            env.step(actions[t % 3])
        return config.episode_steps

    def with_dispatcher(cls):
        dispatcher = cls(config)

        def run() -> int:
            state = building.reset(s := next(seed))
            dispatcher.reset(s)
            for _ in range(config.episode_steps):
                building.step(dispatcher.decide(state))
                state = building.state()
            return config.episode_steps
        return run

    print(f"default building (10 floors, 3 cars), {args.traffic}, one process, "
          f"{args.seconds:.0f} s per figure")
    print(f"  step only (fixed targets):              {_rate(bare, args.seconds):>9,.0f} steps/s")
    print(f"  env step + observation encoding:        {_rate(with_obs, args.seconds):>9,.0f} steps/s")
    for name, cls in HEURISTICS.items():
        label = f"step + snapshot + {name} dispatcher:"
        print(f"  {label:<40}{_rate(with_dispatcher(cls), args.seconds):>9,.0f} steps/s")
    return 0
