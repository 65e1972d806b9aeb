"""`liftshield promise`: what the shield promises for a building, with its derivation and scope."""

from __future__ import annotations

import json

from .shield import derive_promise
from .shield.promise import standing
from .sim.config import BuildingConfig, load_config


def register(sub) -> None:
    p = sub.add_parser("promise", help="print the shield's promise for a building (bounds, envelope, scope)")
    p.add_argument("--n-floors", type=int)
    p.add_argument("--n-elevators", type=int)
    p.add_argument("--config", help="building config TOML")
    p.add_argument("--json", action="store_true", help="print the promise as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    config = load_config(args.config) if args.config else BuildingConfig()
    if args.n_floors is not None or args.n_elevators is not None:
        config = config.with_shape(args.n_floors, args.n_elevators)
    promise = derive_promise(config)
    # With cars out of service, and in a fire recall (docs/shield.md, "Cars out of service").
    n = config.n_elevators
    degraded = [standing(promise, k) for k in range(n - 1, -1, -1)] + [standing(promise, n, True)]
    if args.json:
        print(json.dumps({**promise.to_dict(), "degraded": [d.to_dict() for d in degraded]}, indent=2))
        return 0
    print(promise.summary())
    if promise.why_not:
        print(f"  why not: {promise.why_not}")
    for line in promise.derivation:
        print(f"  {line}")
    fmt = lambda rates: ", ".join(f"{p} {r:g}" for p, r in rates.items())  # noqa: E731
    print(f"  configured rates (per 2 s step): {fmt(promise.rates)}")
    print(f"  standard rates for {config.n_elevators} cars (default x cars/3): {fmt(promise.standard)}")
    print(f"  measured envelope: {fmt(promise.envelope) if promise.envelope else 'none for this building'}")
    print("  degraded:")
    for d in degraded[:3] + degraded[-2:] if len(degraded) > 5 else degraded:
        print(f"    {d.summary()}")
    return 0
