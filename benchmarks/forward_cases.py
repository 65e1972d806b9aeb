"""Capture the forward-model checks a shielded run makes, then time them in isolation.

The shield's bench mixes the forward check with everything else on a noisy machine; this replays
the same (snapshot, proposal, limit, rates, hold) calls many times and reports per-check times,
plus a digest of the results. Used while optimising liftshield/shield/forward.py:

    python benchmarks/forward_cases.py --save /tmp/cases.pkl     # capture (any code version)
    python benchmarks/forward_cases.py --load /tmp/cases.pkl     # time and digest
"""

from __future__ import annotations

import argparse
import hashlib
import pickle
import time

import numpy as np

from liftshield.policies import make_policy
from liftshield.shield import ShieldedDispatcher
from liftshield.shield.forward import ForwardModel
from liftshield.sim.config import BuildingConfig
from liftshield.sim.evaluate import run_episode


def capture(config: BuildingConfig, episodes: int) -> list[tuple]:
    cases = []
    for policy in ("etd", "adversarial", "random"):
        for traffic in ("morning_rush", "evening_rush"):
            sd = ShieldedDispatcher(make_policy(policy, config)(), config)
            check = sd.shield.forward.check

            def recorded(*args, **kwargs):
                cases.append((args, kwargs))
                return check(*args, **kwargs)

            sd.shield.forward.check = recorded
            for seed in range(episodes):
                run_episode(config, traffic, seed, sd)
    return cases


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--save")
    p.add_argument("--load")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    config = BuildingConfig()
    if args.load:
        with open(args.load, "rb") as fh:
            cases = pickle.load(fh)
    else:
        cases = capture(config, args.episodes)
        if args.save:
            with open(args.save, "wb") as fh:
                pickle.dump(cases, fh)
    model = ForwardModel(config)
    best = [float("inf")] * len(cases)
    digest = hashlib.sha256()
    for r in range(args.repeat):
        for k, (a, kw) in enumerate(cases):
            t0 = time.perf_counter()
            res = model.check(*a, **kw)
            best[k] = min(best[k], time.perf_counter() - t0)
            if r == 0:
                digest.update(repr((res.ok, res.worst_wait_s, res.steps)).encode())
    us = np.array(best) * 1e6
    print(f"{len(cases)} checks, best of {args.repeat}: p50 {np.percentile(us, 50):.1f} µs, "
          f"p99 {np.percentile(us, 99):.1f} µs, mean {us.mean():.1f} µs; results {digest.hexdigest()[:16]}")


if __name__ == "__main__":
    main()
