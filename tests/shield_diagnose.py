"""Diagnostics behind docs/shield.md "Session 15" (shielded ETD at a tall building), per episode:

    python tests/shield_diagnose.py overrides --seed 45000 --seeds 4   # whose car rule 4 drives
    python tests/shield_diagnose.py rides --seed 26000 --seeds 10      # why fewer are served

`overrides`: each rule-4 override of ETD's target (policy mode) by the car ETD gave the call to
(the held car, another, none) and, for another, whether ETD's target sends that car through the
call in time and what it holds. `rides`: ETD alone against shielded: passengers boarded and
delivered by the episode's end, the mean ride, and rider-steps carried away from their floors
(a target on the other side of the car from a rider's floor) by the shield's own targets and by
the policy's. Defaults: 20 x 5, evening rush."""

from __future__ import annotations

import argparse
from collections import Counter

from liftshield.policies import make_policy
from liftshield.shield import ShieldedDispatcher
from liftshield.shield.commitments import route_eta
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch.base import car_call_floors


def _episodes(config, traffic, seeds, shielded):
    """Yield (building, state, policy, shield or None, policy targets, applied targets) each step."""
    for seed in seeds:
        pol = make_policy("etd", config)()
        d = ShieldedDispatcher(pol, config) if shielded else None
        b = Building(config, traffic)
        st = b.reset(seed)
        pol.reset(seed) if d is None else d.reset(seed)
        for _ in range(config.episode_steps):
            base = pol.decide(st)
            cmd = base if d is None else d.decide_with(st, base)
            yield b, st, pol, d, base, cmd
            b.step(cmd)
            st = b.state()


def overrides(config, traffic, seeds) -> Counter:
    tally: Counter = Counter()
    for _b, st, pol, d, base, _cmd in _episodes(config, traffic, seeds, True):
        sh = d.shield
        if sh.mode != "policy":
            continue
        for r in d.last_decision.interventions:
            k = next((k for k in sh.calls.values() if k.car == r.car), None) if r.rule == "max_wait" else None
            if k is None:
                continue
            owners = [j for j in pol.assigned_calls().get((k.floor, k.direction), []) if j != k.car]
            if not owners:
                tally["ETD's car is the held one" if k.car in pol.assigned_calls().get((k.floor, k.direction), [])
                      else "ETD gives the call to no car"] += 1
                continue
            tally["ETD's car is another"] += 1
            j = owners[0]
            e = route_eta(st, config, j, base[j], k.floor, k.direction)
            if e is None or e * st.step_s > sh._budget(st, k) - sh.settings.guard_margin_s:
                continue
            held = sh._held_eta(st, k)
            mine = [x for x in sh.calls.values() if x.car == j]
            follows = all(sh._follows(st, j, x, base) for x in mine)
            tally[f"  ETD sends it through in time{'' if held is None or e <= held else ', later than the held car'}:"
                  f" it holds {len(mine)}{', follows them' if mine and follows else ''}"] += 1
    return tally


def rides(config, traffic, seeds) -> dict[str, Counter]:
    out = {}
    for shielded in (False, True):
        t: Counter = Counter()
        last = None
        for b, st, _pol, d, base, cmd in _episodes(config, traffic, seeds, shielded):
            for i, target in enumerate(cmd):
                car = st.cars[i]
                away = sum(1 for g in car_call_floors(car) if (target - car.position) * (g - car.position) < 0)
                if away:
                    t["away, shield" if target != base[i] else "away, policy"] += car.load
            if last is not None and b is not last:
                _count(last, t)
            last = b
        _count(last, t)
        out["shielded" if shielded else "ETD alone"] = t
    return out


def _count(b, t: Counter) -> None:
    ps = b.passengers
    t["spawned"] += len(ps)
    t["boarded"] += sum(p.board >= 0 for p in ps)
    done = [p for p in ps if p.alight >= 0]
    t["delivered"] += len(done)
    t["ride steps"] += sum(p.alight - p.board for p in done)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("overrides", "rides"))
    ap.add_argument("--seed", type=int, default=45000)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--traffic", default="evening_rush")
    ap.add_argument("--n-floors", type=int, default=20)
    ap.add_argument("--n-elevators", type=int, default=5)
    a = ap.parse_args()
    config = BuildingConfig().with_shape(a.n_floors, a.n_elevators)
    seeds = range(a.seed, a.seed + a.seeds)
    n = len(seeds)
    print(f"ETD, {a.n_floors}x{a.n_elevators}, {a.traffic}, seeds {a.seed}..{a.seed + n - 1} (per episode)")
    if a.what == "overrides":
        for k, v in sorted(overrides(config, a.traffic, seeds).items()):
            print(f"{v / n:8.2f}  rule-4 overrides: {k}")
        return
    for name, t in rides(config, a.traffic, seeds).items():
        ride = t["ride steps"] / max(1, t["delivered"]) * config.step_s
        print(f"{name:10s} boarded {t['boarded'] / n:6.1f}  delivered {t['delivered'] / n:6.1f}  ride {ride:5.1f} s"
              f"  rider-steps carried away: by the shield's targets {t['away, shield'] / n:6.1f},"
              f" by the policy's {t['away, policy'] / n:6.1f}")


if __name__ == "__main__":
    main()
