"""The optimised backup window (shield/forward.py) against a plain reference, check by check.

The reference is the forward model written the straightforward way: rebuild the building from the
snapshot, then the public `Building.step` and `Building.state()` with nearest-car each step, the
arrival schedule recomputed per check, nothing cached. Every check a shielded run makes is done
both ways and must give the same result (ok, worst wait, steps), so the shield's decisions cannot
differ either. benchmarks/shield_digest.py does the same at scale, by digest.
"""

from __future__ import annotations

from dataclasses import fields

import pytest

from liftshield.policies import make_policy
from liftshield.shield import ShieldedDispatcher
from liftshield.shield.forward import ForwardModel, ForwardResult
from liftshield.sim.building import Building, Car, Passenger
from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch.base import car_call_floors
from liftshield.sim.dispatch.nearest import nearest_car_targets
from liftshield.sim.evaluate import run_episode
from liftshield.sim.state import DOWN, UP
from liftshield.sim.targets import Command


class _ReferenceArrivals:
    def __init__(self, n_floors: int, up: list[float], down: list[float]):
        self.n_floors, self.up, self.down = n_floors, up, down
        self.acc = [[0.5] * n_floors, [0.5] * n_floors]
        self.count = [[0] * n_floors, [0] * n_floors]

    def arrivals(self, step: int) -> list[tuple[int, int]]:
        out, top = [], self.n_floors - 1
        for k, (rates, d) in enumerate(((self.up, UP), (self.down, DOWN))):
            for f, r in enumerate(rates):
                if r <= 0:
                    continue
                self.acc[k][f] += r
                while self.acc[k][f] >= 1.0:
                    self.acc[k][f] -= 1.0
                    span = (top - f) if d == UP else f
                    if span <= 0:
                        continue
                    j = self.count[k][f] = self.count[k][f] + 1
                    out.append((f, f + d * (1 + (j * 7919) % span)))
        return out


def reference_check(config, state, first, limit_s, rates=None, hold_steps=2, horizon_s=None, keep=None,
                    plan=None):
    b, tpf, now = Building(config, "quiet"), config.ticks_per_floor, state.step
    b.t = now
    b.registered = {UP: list(state.registered_up), DOWN: list(state.registered_down)}
    b.cars = []
    for cs in state.cars:
        car = Car(round(cs.position * tpf))
        car.direction, car.doors = cs.direction, cs.doors_open
        car.dwell = config.dwell_steps if cs.doors_open else 0
        calls = car_call_floors(cs)
        if calls:
            far = max(calls, key=lambda f: (abs(f - cs.position), f))
            car.riders = [Passenger(-1, far, f, now) for f in calls + [far] * max(0, cs.load - len(calls))]
            for p in car.riders:
                p.board = now
        b.cars.append(car)
    pending, top = [], state.n_floors - 1
    for f in range(state.n_floors):
        lit = [d for d, on in ((UP, state.hall_up[f]), (DOWN, state.hall_down[f])) if on]
        if not lit:
            continue
        n = max(state.waiting[f], len(lit))
        for d, k in zip(lit, [n] if len(lit) == 1 else [(n + 1) // 2, n // 2 or 1]):
            oldest = now - round((state.wait_up[f] if d == UP else state.wait_down[f]) / state.step_s)
            span = (top - f) if d == UP else f
            for j in range(k):
                dest = f + d * (1 + (j * span) // k) if span else f
                pending.append((oldest + (j * (now - oldest)) // k, f, d, min(top, max(0, dest))))
    for pid, (arrival, f, d, dest) in enumerate(sorted(pending)):
        p = Passenger(pid, f, dest, arrival)
        b.passengers.append(p)
        b.queues[f][d].append(p)
    up, down = rates or ([0.0] * state.n_floors, [0.0] * state.n_floors)
    b.traffic = _ReferenceArrivals(state.n_floors, up, down)
    known = len(b.passengers)
    horizon = int((horizon_s if horizon_s is not None else 1.5 * limit_s) / state.step_s)
    steps = 0
    keep = dict(keep or {})
    while steps < horizon and not all(p.board >= 0 for p in b.passengers[:known]):
        for i in [i for i, k in keep.items() if b.cars[i].tick == k[0] * b.tpf]:
            # A driven car is released once it stands at its floor, or sent on to its next one.
            if len(keep[i]) > 2 and keep[i][2] is not None:
                keep[i] = (keep[i][2], keep[i][1])
            else:
                del keep[i]
        targets = first if steps < hold_steps else (plan or nearest_car_targets)(
            b.state(), {i: k[0] for i, k in keep.items()} if keep else None)
        b.step(Command(targets, [i for i, k in keep.items() if k[1]]))
        steps += 1
    worst = 0.0
    heads = [q[0].arrival for floor in b.queues for q in floor.values() if q]
    if heads:
        worst = (b.t - min(heads)) * state.step_s
    for p in b.passengers:
        if p.board >= 0:
            worst = max(worst, (p.board - p.arrival) * state.step_s)
    return ForwardResult(worst <= limit_s, worst, steps)


@pytest.mark.parametrize("policy,traffic,config", [
    ("adversarial", "morning_rush", BuildingConfig()),
    ("adversarial:always_lobby", "evening_rush", BuildingConfig()),
    ("etd", "evening_rush", BuildingConfig()),
    # (random and decoy at lunch now spend most steps in the fallback, where the window rarely runs)
    ("adversarial:decoy", "evening_rush", BuildingConfig().with_shape(20, 5)),
])
def test_forward_check_matches_reference(policy, traffic, config):
    sd = ShieldedDispatcher(make_policy(policy, config)(), config)
    fast = sd.shield.forward.check
    compared, kept = [], []

    def both(state, first, limit_s, rates=None, hold_steps=2, horizon_s=None, keep=None, plan=None):
        # The window's plan (ETD at 20 x 5) is a fresh copy per rollout: the reference takes its own.
        got = fast(state, first, limit_s, rates, hold_steps=hold_steps, horizon_s=horizon_s, keep=keep, plan=plan)
        want = reference_check(config, state, first, limit_s, rates, hold_steps, horizon_s, keep,
                               None if plan is None else sd.shield._window_plan())
        kept.append(bool(keep))
        assert got == want, (state.step, hold_steps)
        compared.append(got)
        return got

    sd.shield.forward.check = both
    for seed in range(6):  # until the window has both passed and failed (bounded)
        run_episode(config, traffic, seed, sd)
        if seed >= 1 and {r.ok for r in compared} == {True, False}:
            break
    assert len(compared) > 30  # the window ran, failing and passing
    assert {r.ok for r in compared} == {True, False}
    # Where committed cars run express (always where the promise needs it, 20x5; where a capture
    # or a fill could make them late, at 10x3) the window models the cars the shield drives.
    if sd.shield.promise.express:
        assert any(kept)


def test_scratch_snapshot_is_the_snapshot():
    """The forward model's cheap per-step snapshot holds exactly what state() holds."""
    config = BuildingConfig()
    names = [f.name for f in fields(type(Building(config).state()))]
    car_names = [f.name for f in fields(type(Building(config).state().cars[0]))]
    for traffic, seed in (("morning_rush", 0), ("evening_rush", 1)):
        b = Building(config, traffic)
        b.reset(seed)
        dispatcher = make_policy("random", config)()
        dispatcher.reset(seed)
        for _ in range(config.episode_steps):
            s, x = b.state(), b.scratch_state()
            for n in names:
                if n != "cars":
                    assert getattr(x, n) == getattr(s, n), n
            for cs, cx in zip(s.cars, x.cars, strict=True):
                assert [getattr(cx, n) for n in car_names] == [getattr(cs, n) for n in car_names]
                assert (cx.floor, cx.at_floor) == (cs.floor, cs.at_floor)
            assert x.hall_calls() == s.hall_calls() and x.n_elevators == s.n_elevators
            assert nearest_car_targets(x) == nearest_car_targets(s)
            b.step(dispatcher.decide(s))


def test_bench_shield_repeat_keeps_the_fastest(capsys):
    from liftshield import cli

    args = ["bench", "shield", "--episodes", "1", "--policy", "nearest", "--traffic", "evening_rush"]
    assert cli.main([*args, "--repeat", "2"]) == 0
    out = capsys.readouterr().out
    assert "fastest of 2 runs" in out and "two forward runs in" in out
    assert cli.main([*args, "--repeat", "0"]) == 2
    assert "--repeat" in capsys.readouterr().err
