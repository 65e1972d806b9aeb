"""Where the shield's served shortfall comes from: a policy unshielded and shielded on the same
seeds, at the episode's end, how many are delivered, aboard and waiting, the mean ride, and the
rider-steps spent moving away from the rider's floor (a car carrying riders away), split by
the mode and the kind of the shield's record that set that car's target that step ("policy"
with no record: the controller's own target) (docs/shield.md, "Session 22"):

    PYTHONPATH=$PWD .venv/bin/python tests/served_trips.py --n-floors 20 --n-elevators 5 --traffic evening_rush --seed 53000 --seeds 40

"served" is delivered by the episode's end, as `liftshield eval` counts it: a longer ride near
the end is a passenger not yet delivered."""

from __future__ import annotations

import argparse
import re
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

from liftshield.shield import ShieldedDispatcher
from liftshield.sim.building import Building

from shield_sweep import _factory, shape_config


def _kind(reason: str) -> str:
    """A record's reason without its figures: the kind of move that set the target."""
    return re.sub(r"\d+", "N", reason.split("; ")[0].split(":")[0])[:60]


def episode(job: tuple) -> tuple:
    """-> (shielded, delivered, aboard, waiting, mean ride in s, Counter of rider-steps away
    by (mode, record kind))."""
    name, pattern, seed, shape, shielded = job
    config = shape_config(shape)
    policy = _factory(name, config)()
    dispatcher = ShieldedDispatcher(policy, config) if shielded else policy
    b = Building(config, pattern)
    state = b.reset(seed)
    dispatcher.reset(seed)
    away: Counter[tuple[str, str]] = Counter()
    for _ in range(config.episode_steps):
        targets = dispatcher.decide(state)
        why, mode = {}, "policy"
        if shielded:
            mode = dispatcher.last_decision.mode
            why = {r.car: _kind(r.reason) for r in dispatcher.last_decision.interventions if r.car >= 0}
        before = [(car.tick, list(car.riders)) for car in b.cars]
        b.step(targets)
        state = b.state()
        for i, ((tick, riders), car) in enumerate(zip(before, b.cars)):
            moved = car.tick - tick
            n = sum(1 for p in riders if p in car.riders and moved * (p.dest * b.tpf - tick) < 0)
            if n:
                away[(mode, why.get(i, "(no record)"))] += n
    done = [p for p in b.passengers if p.alight >= 0]
    aboard = sum(1 for p in b.passengers if p.board >= 0 > p.alight and p.left < 0)
    waiting = sum(1 for p in b.passengers if p.board < 0 and p.left < 0)
    ride = sum(p.alight - p.board for p in done) / max(1, len(done)) * config.step_s
    return shielded, len(done), aboard, waiting, ride, away


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="etd")
    p.add_argument("--traffic", default="evening_rush")
    p.add_argument("--n-floors", type=int, default=20)
    p.add_argument("--n-elevators", type=int, default=5)
    p.add_argument("--seed", type=int, default=53000)
    p.add_argument("--seeds", type=int, default=40)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--top", type=int, default=12, help="list this many record kinds")
    a = p.parse_args(argv)
    shape = (a.n_floors, a.n_elevators)
    jobs = [(a.policy, a.traffic, s, shape, on) for s in range(a.seed, a.seed + a.seeds) for on in (False, True)]
    with ProcessPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(episode, jobs, chunksize=2))
    print(f"{a.policy} unshielded / shielded, {shape[0]}x{shape[1]}, {a.traffic}, seeds {a.seed}..{a.seed + a.seeds - 1}"
          f" (per episode, at its end)")
    for on in (False, True):
        r = [x for x in rows if x[0] == on]
        n = len(r)
        total = sum(sum(x[5].values()) for x in r) / n
        print(f"{'shielded' if on else 'alone':9s} delivered {sum(x[1] for x in r) / n:6.2f}  aboard"
              f" {sum(x[2] for x in r) / n:5.2f}  waiting {sum(x[3] for x in r) / n:5.2f}  mean ride"
              f" {sum(x[4] for x in r) / n:5.2f} s  rider-steps carried away {total:6.1f}")
    by: Counter[tuple[str, str]] = Counter()
    for x in rows:
        if x[0]:
            by.update(x[5])
    n = a.seeds
    print("shielded, rider-steps carried away per episode by mode and the record that set the target:")
    for (mode, kind), v in by.most_common(a.top):
        print(f"  {v / n:6.1f}  {mode:8s}  {kind}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
