"""What the rollback monitor's intervention-rate threshold separates (docs/deployment.md,
"Automatic rollback"): the share of decisions the controller's shield changed or held in its
fallback, overall and in the worst 30-step window, per policy and pattern, shield on.

    python benchmarks/rollback_thresholds.py etd models/default.onnx adversarial [--seeds 6]

Seeds 600,000.. (clear of evaluation, tuning, the gate's 500,000.. and training)."""

from __future__ import annotations

import argparse
from collections import deque

from liftshield.deploy.monitors import RedFlagSettings
from liftshield.policies import make_policy
from liftshield.shield import ShieldedDispatcher
from liftshield.sim.building import Building
from liftshield.sim.config import PATTERNS, BuildingConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("policies", nargs="+")
    ap.add_argument("--seeds", type=int, default=6)
    args = ap.parse_args()
    cfg, window = BuildingConfig(), RedFlagSettings().window_steps
    for spec in args.policies:
        for pattern in PATTERNS:
            worst = repaired = steps = 0
            for seed in range(600_000, 600_000 + args.seeds):
                b = Building(cfg, pattern)
                state = b.reset(seed)
                d = ShieldedDispatcher(make_policy(spec, cfg)(), cfg)
                d.reset(seed)
                recent: deque[bool] = deque(maxlen=window)
                for _ in range(cfg.episode_steps):
                    targets = d.decide(state)
                    dec = d.last_decision  # the monitor's rule (deploy/rollout.py, after_decide)
                    rep = dec.mode == "fallback" or any(i.car >= 0 for i in dec.interventions)
                    recent.append(rep)
                    repaired, steps = repaired + rep, steps + 1
                    if len(recent) == window:
                        worst = max(worst, sum(recent) / window)
                    b.step(targets)
                    state = b.state()
            print(f"{spec:<22} {pattern:<13} changed {repaired / steps:6.1%} of decisions, "
                  f"worst {window}-step window {worst:5.0%}", flush=True)


if __name__ == "__main__":
    main()
