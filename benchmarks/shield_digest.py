"""Digest of every shield decision, to prove a speed change alters none of them.

Runs the shielded dispatcher (as `liftshield eval --shield on` does) for heuristics and adversaries
x the four patterns x a few seeds, on the default building and a 20-floor, 5-car one, and hashes
each decision (targets, every intervention record, mode) and, separately, every forward-model
result (ok, worst wait, steps). Record on the old code, compare on the new:

    python benchmarks/shield_digest.py --save /tmp/before.json
    python benchmarks/shield_digest.py --check /tmp/before.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time

from liftshield.policies import make_policy
from liftshield.shield import ShieldedDispatcher
from liftshield.shield.adversaries import ADVERSARIES, Garbage
from liftshield.sim.building import Building
from liftshield.sim.config import PATTERNS, BuildingConfig

POLICIES = ["etd", "nearest", "scan", "random", *(f"adversarial:{a}" for a in ADVERSARIES), "garbage"]


def run(config: BuildingConfig, policy: str, pattern: str, seeds: list[int]) -> dict:
    inner = (lambda: Garbage(config)) if policy == "garbage" else make_policy(policy, config)
    sd = ShieldedDispatcher(inner(), config)
    dec, fwd = hashlib.sha256(), hashlib.sha256()
    check = sd.shield.forward.check
    n_fwd = 0

    def recorded(*args, **kwargs):
        nonlocal n_fwd
        res = check(*args, **kwargs)
        fwd.update(repr((res.ok, res.worst_wait_s, res.steps)).encode())
        n_fwd += 1
        return res

    sd.shield.forward.check = recorded  # this dispatcher's shield only
    n = 0
    for seed in seeds:
        building = Building(config, pattern)
        state = building.reset(seed)
        sd.reset(seed)
        for _ in range(config.episode_steps):
            targets = sd.decide(state)
            d = sd.last_decision
            recs = [(r.rule, r.car, repr(r.proposed), r.applied, r.reason, r.time_s)
                    for r in d.interventions]
            dec.update(repr((targets, d.mode, recs)).encode())
            n += 1
            building.step(targets)
            state = building.state()
    return {"decisions": n, "forward_checks": n_fwd, "decision_digest": dec.hexdigest(),
            "forward_digest": fwd.hexdigest()}


def collect(seeds: int) -> dict:
    out = {}
    for label, config, k in (("default", BuildingConfig(), seeds),
                             ("20x5", BuildingConfig().with_shape(20, 5), max(1, seeds // 3))):
        for policy in POLICIES:
            for pattern in PATTERNS:
                t0 = time.perf_counter()
                r = run(config, policy, pattern, list(range(k)))
                out[f"{label}/{policy}/{pattern}"] = r
                print(f"{label:<8} {policy:<30} {pattern:<13} {r['decisions']:>6} decisions "
                      f"{r['forward_checks']:>5} checks {r['decision_digest'][:12]} "
                      f"{r['forward_digest'][:12]} {time.perf_counter() - t0:6.1f} s", flush=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, default=3, help="seeds per row (a third on the 20x5 building)")
    p.add_argument("--save")
    p.add_argument("--check")
    args = p.parse_args()
    out = collect(args.seeds)
    total = sum(r["decisions"] for r in out.values())
    checks = sum(r["forward_checks"] for r in out.values())
    print(f"{len(out)} rows, {total} decisions, {checks} forward checks")
    if args.save:
        with open(args.save, "w") as fh:
            json.dump(out, fh, indent=1)
    if args.check:
        with open(args.check) as fh:
            ref = json.load(fh)
        bad = [k for k in ref if ref[k] != out.get(k)] + [k for k in out if k not in ref]
        for k in bad:
            print(f"DIFFERS: {k}: {ref.get(k)} != {out.get(k)}")
        print("identical" if not bad else f"{len(bad)} rows differ")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
