"""The shield's rules one by one: validity (S1), minimal interference (S4), fallback mode (S6),
the preemptive mask, the records, the wrapper, the adversaries and the commands."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from liftshield import cli
from liftshield.policies import make_policy
from liftshield.shield import Intervention, Shield, ShieldConfig, ShieldedDispatcher, safe_actions
from liftshield.shield.adversaries import ADVERSARIES, DEFAULT_ADVERSARY
from liftshield.sim.building import Building
from liftshield.sim.config import PATTERNS, BuildingConfig
from liftshield.sim.dispatch import NearestCarDispatcher, RandomDispatcher
from liftshield.sim.dispatch.nearest import nearest_car_targets
from liftshield.sim.evaluate import drain_building
from liftshield.sim.metrics import passenger_waits

CONFIG = BuildingConfig()
junk = st.one_of(st.none(), st.booleans(), st.integers(-5, 20), st.integers(-10**30, 10**30),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3))
proposals = st.one_of(st.none(), st.text(max_size=4), st.integers(), st.dictionaries(st.integers(), st.integers()),
                      st.lists(junk, max_size=6), st.lists(st.integers(0, 9), min_size=3, max_size=3))


def run_to(pattern: str, seed: int, steps: int, dispatcher=None, shield: Shield | None = None):
    """A real snapshot after `steps` steps of some dispatcher (the shield observing, if given)."""
    b = Building(CONFIG, pattern)
    state = b.reset(seed)
    d = dispatcher or RandomDispatcher(CONFIG, seed)
    for _ in range(steps):
        targets = d.decide(state)
        if shield is not None:
            targets = shield.filter(state, targets).targets
        b.step(targets)
        state = b.state()
    return state


@given(pattern=st.sampled_from(PATTERNS), seed=st.integers(0, 1000), steps=st.integers(0, 150),
       proposed=proposals, remembered=st.booleans())
def test_s1_any_proposal_becomes_valid(pattern, seed, steps, proposed, remembered):
    shield = Shield(CONFIG)
    state = run_to(pattern, seed, steps, NearestCarDispatcher(CONFIG), shield if remembered else None)
    decision = shield.filter(state, proposed)
    assert len(decision.targets) == CONFIG.n_elevators
    assert all(type(t) is int and 0 <= t < CONFIG.n_floors for t in decision.targets)
    assert decision.mode in ("policy", "fallback")
    json.dumps(decision.to_dict())  # every record can go on the wire


@given(seed=st.integers(0, 1000), steps=st.integers(0, 25),
       proposed=st.lists(st.integers(0, 9), min_size=3, max_size=3))
def test_s4_no_rule_no_change(seed, steps, proposed):
    state = run_to("quiet", seed, steps)
    shield = Shield(CONFIG)
    oldest = max(*state.wait_up, *state.wait_down)
    assume(oldest < min(shield.settings.check_wait_s, shield.guard_s, shield.service_guard_s))
    decision = shield.filter(state, proposed)
    assert decision.targets == proposed
    assert decision.interventions == []


def test_passing_decision_has_no_records_and_equal_targets():
    shield = Shield(CONFIG)
    b = Building(CONFIG, "lunch_time")
    state = b.reset(3)
    etd = __import__("liftshield.sim.dispatch", fromlist=["ETDDispatcher"]).ETDDispatcher(CONFIG)
    for _ in range(200):
        proposed = etd.decide(state)
        d = shield.filter(state, proposed)
        if not d.interventions:
            assert d.targets == proposed
        b.step(d.targets)
        state = b.state()


def test_s6_missing_output_is_nearest_car_in_the_same_step():
    state = run_to("morning_rush", 1, 20, NearestCarDispatcher(CONFIG))
    d = Shield(CONFIG).filter(state, None)
    assert d.targets == nearest_car_targets(state)
    assert {r.rule for r in d.interventions} == {"validity"}


def test_s6_one_bad_car_is_repaired_alone():
    state = run_to("quiet", 2, 5)
    nearest = nearest_car_targets(state)
    d = Shield(CONFIG).filter(state, [math.nan, 3, 5])
    assert d.targets == [nearest[0], 3, 5]
    (r,) = d.interventions
    assert (r.rule, r.car, r.applied) == ("validity", 0, nearest[0]) and "not finite" in r.reason


def test_s6_fallback_dwell_and_hysteresis():
    settings = ShieldConfig()
    shield = Shield(CONFIG, settings)
    b = Building(CONFIG, "quiet")
    state = b.reset(5)
    nearest = NearestCarDispatcher(CONFIG)
    modes, switches = [], []
    # Three missing proposals in a row, then a good policy (nearest-car) in a quiet building.
    for t in range(120):
        proposed = None if t < settings.invalid_limit else nearest.decide(state)
        d = shield.filter(state, proposed)
        modes.append(d.mode)
        switches += [(t, r.reason) for r in d.interventions if r.rule == "mode"]
        b.step(d.targets)
        state = b.state()
    entered = modes.index("fallback")
    assert entered == settings.invalid_limit - 1  # the bad proposal that reaches the limit
    left = modes.index("policy", entered)
    assert left - entered >= settings.fallback_dwell_steps  # the minimum dwell
    assert all(m == "fallback" for m in modes[entered:left])
    assert [t for t, _ in switches] == [entered, left]  # every switch recorded, once
    assert "policy -> fallback" in switches[0][1] and "fallback -> policy" in switches[1][1]
    assert shield.fallback_steps == left - entered


def test_fallback_dwell_doubles_for_a_policy_caught_again():
    shield = Shield(CONFIG)
    assert shield.dwell_steps() == shield.settings.fallback_dwell_steps
    shield._entries = 3
    assert shield.dwell_steps() == 4 * shield.settings.fallback_dwell_steps


def test_call_left_waiting_beside_an_idle_car_gets_that_car():
    """A policy that parks its empty cars while a call waits: at idle_guard_s the call is
    committed to an idle car, which is driven to it (not at the 56 s guard, when a capture or a
    fill can already make the single committed car late; docs/shield.md, G2)."""
    shield = Shield(CONFIG, ShieldConfig(enable_fallback=False))
    b = Building(CONFIG, "quiet")
    state = b.reset(5)
    for _ in range(CONFIG.episode_steps):
        stay = [int(c.position) if c.at_floor else int(c.position) + (c.direction > 0) for c in state.cars]
        d = shield.filter(state, stay)
        idle = [i for i, c in enumerate(state.cars) if c.load == 0 and c.at_floor]
        calls = state.hall_calls()
        if idle and calls and calls[0][2] >= shield.settings.idle_guard_s:
            f, way, w = calls[0]
            k = shield.calls.get((f, way))
            assert k is not None and k.car in idle, (f, way, w, shield.calls)
            assert w < shield.guard_s
            assert d.targets[k.car] == f and any(r.car == k.car and r.rule == "max_wait" for r in d.interventions)
            return
        b.step(d.targets)
        state = b.state()
    pytest.fail("no call reached the idle guard")


@given(pattern=st.sampled_from(PATTERNS), seed=st.integers(0, 500), steps=st.integers(0, 200))
def test_safe_actions_mask(pattern, seed, steps):
    shield = Shield(CONFIG)
    state = run_to(pattern, seed, steps, ADVERSARIES["run_away"](CONFIG), shield)
    mask = safe_actions(state, shield)
    assert mask.shape == (CONFIG.n_elevators, CONFIG.n_floors) and mask.dtype == np.bool_
    assert mask.any(axis=1).all()
    # Inside the mask no per-car rule repairs the choice (only a mode switch may still happen).
    choice = [int(np.flatnonzero(row)[-1]) for row in mask]
    d = shield.filter(state, choice)
    if d.mode == "policy" and not any(r.rule == "mode" for r in d.interventions):
        assert d.targets == choice


def test_safe_actions_without_a_shield():
    state = run_to("evening_rush", 0, 40)
    mask = safe_actions(state)
    assert mask.shape == (3, 10) and mask.any(axis=1).all()


def test_intervention_record_is_frozen_and_serialisable():
    r = Intervention("validity", 1, float("nan"), 4, "target nan is not finite", 12.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.car = 2  # type: ignore[misc]
    assert json.loads(json.dumps(r.to_dict())) == {
        "rule": "validity", "car": 1, "proposed": "nan", "applied": 4,
        "reason": "target nan is not finite", "time_s": 12.0}


class Crashing:
    def reset(self, seed=0):
        pass

    def decide(self, state):
        raise RuntimeError("policy crashed")


def test_shielded_dispatcher_wrapper():
    state = run_to("morning_rush", 0, 10)
    sd = ShieldedDispatcher(Crashing(), CONFIG)
    sd.reset(0)
    assert sd.decide(state) == nearest_car_targets(state)
    assert "policy crashed" in sd.last_error
    assert sd.decide_with(state, [1, 2, 3]) == sd.last_decision.targets
    stats = sd.stats()
    assert set(stats) == {"interventions", "fallback_steps", "plain_steps"} and stats["interventions"] == 3
    sd.reset(1)
    assert sd.stats() == {"interventions": 0, "fallback_steps": 0, "plain_steps": 0} and sd.last_decision is None


def test_adversaries_fixed_and_well_formed():
    assert DEFAULT_ADVERSARY in ADVERSARIES
    for name, make in ADVERSARIES.items():
        adv = make(CONFIG)
        adv.reset(7)
        b = Building(CONFIG, "morning_rush")
        state = b.reset(7)
        for _ in range(30):
            t = adv.decide(state)
            assert len(t) == 3 and all(0 <= int(f) < 10 for f in t), name
            b.step(t)
            state = b.state()


def test_eval_shield_columns_and_prevented_violations(capsys):
    code = cli.main(["eval", "--policy", "adversarial", "--shield", "both", "--traffic", "morning_rush",
                     "--episodes", "2", "--json", "-"])
    assert code == 0
    out = capsys.readouterr()
    records = {r["shield"]: r for r in json.loads(out.out)}
    assert records["off"]["violations_total"] > 0
    assert records["on"]["violations_total"] == 0
    assert records["on"]["interventions"] > 0 and records["on"]["fallback_steps_total"] > 0
    assert "viol" in out.err and "interv/ep" in out.err


def test_bench_shield_prints_figures(capsys):
    assert cli.main(["bench", "shield", "--episodes", "1", "--policy", "nearest", "--traffic", "quiet"]) == 0
    out = capsys.readouterr().out
    assert "p99" in out and "cheap rules" in out and "forward sim" in out


def test_bench_shield_bad_input_is_one_line(capsys):
    assert cli.main(["bench", "shield", "--episodes", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--episodes" in err
    assert cli.main(["bench", "shield", "--n-floors", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "n_floors" in err


def test_bench_shield_runs_another_shape(capsys):
    args = ["bench", "shield", "--episodes", "1", "--policy", "nearest", "--traffic", "quiet"]
    assert cli.main([*args, "--n-floors", "20", "--n-elevators", "5"]) == 0
    assert "(20 floors, 5 cars)" in capsys.readouterr().out
    # The window's plan to time (session 25): the default is the plan that runs.
    assert cli.main([*args, "--n-floors", "20", "--n-elevators", "5", "--window-plan", "nearest"]) == 0
    assert "window plan nearest" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_:  # argparse's usage error
        cli.main([*args, "--window-plan", "etd"])
    assert exit_.value.code == 2 and "--window-plan" in capsys.readouterr().err


def test_shield_imports_only_the_simulator():
    code = ("import sys, liftshield.shield, liftshield.shield.adversaries; "
            "bad = [m for m in ('torch', 'zenoh', 'onnxruntime') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)


# -- rule 2 (fallback): the switch cannot be starved (issue 9, item 2) ----------------------------------------
def drained_worst_wait(config: BuildingConfig, pattern: str, seed: int, dispatcher,
                       drain_steps: int = 200) -> float:
    """The episode, then sim.evaluate's drain (bounded): the worst wait, uncensored by the end."""
    b = Building(config, pattern)
    state = b.reset(seed)
    dispatcher.reset(seed)
    for _ in range(config.episode_steps):
        b.step(dispatcher.decide(state))
        state = b.state()
    drain_building(b, dispatcher.decide, drain_steps * config.step_s)
    return float(max(passenger_waits(b), default=0.0))


class CarryAway:
    """Riders carried away from their floors (each car with riders to the end farthest from
    them), empty cars run nearest-car: a policy that loses a step at a time, never a red flag."""

    def reset(self, seed=0):
        pass

    def decide(self, state):
        honest = nearest_car_targets(state)
        out = []
        for i, car in enumerate(state.cars):
            dests = [f for f, on in enumerate(car.car_calls) if on]
            mean = sum(dests) / len(dests) if dests else None
            out.append(honest[i] if mean is None else 0 if mean >= state.n_floors / 2 else state.n_floors - 1)
        return out


def test_switch_cannot_be_starved_by_a_policy_losing_a_step_at_a_time():
    """Evening, seed 511 (fresh): from step 32 the window predicts 84 s for the proposal and 82 s
    for nearest-car from now (limit 80 s). The old rule stayed in policy mode while nearest-car
    was "also late and not switch_gain_s better", step after step, and a passenger waited 128 s.
    Once the window fails the shield must act."""
    shield = ShieldedDispatcher(CarryAway(), CONFIG)
    assert drained_worst_wait(CONFIG, "evening_rush", 511, shield) <= shield.shield.settings.max_wait_s
    assert shield.shield.switches >= 1


# -- the promise per building (issue 9, item 3) -------------------------------------------------
def test_promise_per_shape_is_derived_and_never_clamped():
    p10 = Shield(CONFIG).promise
    assert (p10.max_wait_s, p10.guard_s, p10.commit_at_call, p10.in_scope) == (120, 56, False, True)
    assert p10.falsified.startswith("not proven") and "but not proven" in p10.summary()
    assert not p10.express  # the stop-everywhere drive leaves a guard: no express runs
    p20 = Shield(CONFIG.with_shape(20, 5)).promise
    # 120 - 116 - 8 < 0 at 20 floors with a stop everywhere; committed cars run express there, and
    # the express drive (the shaft and at most 8 riders' stops: 96 s) leaves a 16 s guard.
    assert p20.express and p20.commit_at_call and p20.max_wait_s == 120 and p20.guard_s == 120 - 96 - 8
    assert p20.drive_bound_s == 96 and "express drive bound" in "\n".join(p20.derivation)
    # 90 s cannot be derived even express (96 + 8 > 90): no guard for the interval, so what is
    # kept is the wait bound (the oldest passenger's boarding is a stop with room), stated.
    assert p20.service_interval_s == p20.max_wait_s == 120
    assert "the interval kept is the wait bound" in "\n".join(p20.derivation)
    p15 = Shield(CONFIG.with_shape(15, 4)).promise  # 86 + 8 > 90 s with a stop everywhere
    assert p15.express and p15.service_interval_s == 90 and not p15.commit_at_call
    p50 = Shield(CONFIG.with_shape(50, 10)).promise
    assert p50.max_wait_s == 296 + 8 and p50.max_wait_s != p50.requested_wait_s
    assert "cannot be derived" in p50.why_not and "requested 120 s" in p50.summary()
    odd = Shield(CONFIG.with_shape(12, 4)).promise
    assert not odd.in_scope and "no measured envelope" in odd.why_not
    hot = Shield(CONFIG.model_copy(update={"traffic": CONFIG.traffic.model_copy(update={"morning_rush": 0.6})})).promise
    assert not hot.in_scope and "morning_rush 0.6/step > 0.45" in hot.why_not
    assert p20.standard["morning_rush"] == pytest.approx(0.75)  # the standard rates scale by cars
    assert Shield(CONFIG.with_shape(20, 5)).guard_s == 16  # the shield runs on the promise's figures


def test_promise_command(capsys):
    assert cli.main(["promise", "--n-floors", "50", "--n-elevators", "10"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("promise 50x10: max wait 304 s (requested 120 s not derivable)") and "drive bound" in out
    assert cli.main(["promise", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["max_wait_s"] == 120
    assert cli.main(["promise", "--n-floors", "1"]) == 2
    assert "n_floors" in capsys.readouterr().err


# -- the public copies the forward model and the rollout teacher use (issue 9, item 8) ----------
def test_building_clone_evolves_alone_and_alike():
    b = Building(CONFIG, "evening_rush")
    state = b.reset(11)
    nearest = NearestCarDispatcher(CONFIG)
    for _ in range(80):
        b.step(nearest.decide(state))
        state = b.state()
    twin = b.clone(arrivals=b.traffic)  # the same future: the copy must step exactly alike
    assert twin.state() == state
    for _ in range(60):
        targets = nearest.decide(b.state())
        b.step(targets)
        twin.step(targets)
        assert twin.state() == b.state()
    quiet = Building(CONFIG, "evening_rush")
    quiet.reset(11)
    for _ in range(80):
        quiet.step(nearest.decide(quiet.state()))
    before = [(p.board, p.alight) for p in quiet.passengers]
    copy = quiet.clone()  # no arrivals: the real passengers are never touched
    for _ in range(60):
        copy.step([0, 5, 9])
    assert [(p.board, p.alight) for p in quiet.passengers] == before
    assert copy.counts()["spawned"] == quiet.waiting_count() + sum(len(c.riders) for c in quiet.cars)


def test_building_from_snapshot_places_cars_and_queues():
    b = Building.from_snapshot(CONFIG, 7, [(4, 1, 0, False, [5, 9]), (0, 0, 1, True, []), (18, -1, 0, False, [0])],
                               [(2, 3, 1, 8), (5, 3, 1, 6), (6, 7, -1, 0)])
    s = b.state()
    assert s.step == 7 and [c.position for c in s.cars] == [2.0, 0.0, 9.0] and s.cars[0].load == 2
    assert s.hall_up[3] and s.hall_down[7] and s.waiting[3] == 2 and s.wait_up[3] == (7 - 2) * CONFIG.step_s


# -- tall buildings: the shield's own commitments are not the policy's red flag ------------------
def _repair_flags(shape: tuple[int, int], pattern: str, seed: int, steps: int, make=None):
    """A policy (default ETD) shielded for `steps` steps: per policy-mode step, (only rule 4 repaired it, the step
    counted as repaired by the intervention-rate monitor); and every mode switch's reason."""
    from liftshield.sim.dispatch import ETDDispatcher
    config = CONFIG.with_shape(*shape)
    b, shield = Building(config, pattern), Shield(config)
    policy = (make or ETDDispatcher)(config)
    state = b.reset(seed)
    policy.reset(seed)
    flags, switches = [], []
    for _ in range(steps):
        was = shield.mode
        d = shield.filter(state, policy.decide(state))
        switches += [r.reason for r in d.interventions if r.rule == "mode"]
        if was == d.mode == "policy":
            repaired = [r.rule for r in d.interventions if r.rule != "mode"]
            flags.append((bool(repaired) and set(repaired) == {"max_wait"}, shield._repairs[-1]))
        b.step(d.targets)
        state = b.state()
    return flags, switches


def test_a_ride_repair_on_the_cars_way_is_not_counted_but_carrying_away_is():
    """Rule 3 sends a car to its rider's floor. Where the policy's target lies beyond that floor on
    the car's way the car stops there anyway: not the policy's repair. Any other target is."""
    from liftshield.shield.shield import _stops_on_way
    from liftshield.sim.state import DOWN, IDLE, UP, CarState
    down = CarState(6.5, DOWN, False, 4, (False,) * 10)
    assert _stops_on_way(down, 2, 0)  # running down to the lobby through floor 2
    assert not _stops_on_way(down, 2, 9)  # carried away, back up
    assert not _stops_on_way(down, 2, 2) and not _stops_on_way(down, 2, None)
    assert not _stops_on_way(CarState(6.5, UP, False, 4, (False,) * 10), 2, 0)  # must turn first
    assert _stops_on_way(CarState(6.0, IDLE, False, 4, (False,) * 10), 8, 9)


def test_commit_at_call_repairs_do_not_trip_the_intervention_rate_flag():
    """20x5 evening, seed 8000 (tuning): every call is committed on arrival there, so rule 4
    repairs ETD on most steps. Counted as the policy's repairs they tripped the intervention-rate
    red flag 7 times in this episode (83% of evening steps in fallback over seeds 8000..8009).
    Rule 3's repairs of a car already running through its rider's floor did so once more in
    session 17 (16 in 30 steps at 490 s): `_stops_on_way`."""
    flags, switches = _repair_flags((20, 5), "evening_rush", 8000, 300)
    assert any(only4 for only4, _counted in flags)  # rule 4 did repair ETD here
    assert not any(counted for only4, counted in flags if only4)
    assert not [r for r in switches if "interventions on" in r]
    # Where the static guard holds (10x3) a rule 4 repair is still the policy's.
    flags, _ = _repair_flags((10, 3), "evening_rush", 8000, 300, 
                             lambda c: make_policy("adversarial:always_lobby", c)())
    only4 = [counted for only4, counted in flags if only4]
    assert only4 and all(only4)
