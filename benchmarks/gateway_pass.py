"""What the building gateway's second shield pass costs: each policy under the controller's shield
alone, and under the deployed composition (controller shield, then the gateway's), on the same
seeds; how many commands the gateway changed. In-process, so exactly what the services apply.

    PYTHONPATH=. python benchmarks/gateway_pass.py [--episodes 10] [--seed 500000] [POLICY ...]
"""

from __future__ import annotations

import argparse

from liftshield.controller.gateway import Deployed
from liftshield.policies import make_policy
from liftshield.shield import ShieldedDispatcher
from liftshield.sim.config import PATTERNS, BuildingConfig
from liftshield.sim.evaluate import eval_seeds, evaluate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("policies", nargs="*", default=["etd", "models/default.onnx", "adversarial"])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=500_000)
    args = p.parse_args()
    config, seeds = BuildingConfig(), eval_seeds(args.seed, args.episodes)
    print(f"seeds {seeds[0]}..{seeds[-1]}; avg wait s / max wait s / violations")
    for name in args.policies:
        factory = make_policy(name, config)
        for pattern in PATTERNS:
            one = evaluate(config, pattern, seeds, lambda: ShieldedDispatcher(factory(), config))
            made: list[Deployed] = []

            def deployed():
                made.append(Deployed(ShieldedDispatcher(factory(), config), config))
                return made[-1]

            two = evaluate(config, pattern, seeds, deployed)
            g = made[0].gateway
            print(f"{name:<22} {pattern:<13} controller shield {one['avg_wait_s']:6.2f} "
                  f"{one['max_wait_s']:5.0f} {one['violations_total']:3d}   + gateway "
                  f"{two['avg_wait_s']:6.2f} {two['max_wait_s']:5.0f} {two['violations_total']:3d}"
                  f"   gateway changed {g.repaired_commands}/{g.commands} commands", flush=True)


if __name__ == "__main__":
    main()
