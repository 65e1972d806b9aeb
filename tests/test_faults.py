"""Car service modes, faults and fire recall (issue 13): the building's rules (docs/model.md,
"Service modes and faults"), conservation in every faulted episode, the scenario file's checks,
the wire field, the observation mask, and the shield's S1-S6 with drawn fault schedules judged
against the degraded promise (shield/promise.py `standing`, `judge_waits`)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from liftshield.controller import protocol as P
from liftshield.shield import ShieldedDispatcher
from liftshield.shield.adversaries import ADVERSARIES
from liftshield.shield.promise import derive_promise, judge_waits, standing
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig, make_config
from liftshield.sim.dispatch.etd import ETDDispatcher
from liftshield.sim.dispatch.nearest import NearestCarDispatcher
from liftshield.sim.evaluate import drain_building
from liftshield.sim.faults import (CAR_FAULTS, FaultError, FaultEvent, FaultSchedule, FaultRates,
                                   load_faults, random_schedule)
from liftshield.sim.observation import Observer, encode, obs_dim

CONFIG = BuildingConfig()
THOROUGH = settings().max_examples > 100


def _conserved(b: Building) -> None:
    """spawned = waiting + riding + delivered + evacuated + refused, and each passenger is in
    exactly one place: the ledger's fate agrees with the queues and the cars."""
    c = b.counts()
    assert c["spawned"] == c["waiting"] + c["riding"] + c["delivered"] + c["evacuated"] + c["refused"], c
    queued = [p.pid for f in b.queues for q in f.values() for p in q]
    riding = [p.pid for car in b.cars for p in car.riders]
    assert len(set(queued) | set(riding)) == len(queued) + len(riding)  # nobody in two places
    fate = {}
    for p in b.passengers:
        assert not (p.alight >= 0 and p.left >= 0), p.pid  # delivered or left, never both
        fate[p.pid] = ("left" if p.left >= 0 else "delivered" if p.alight >= 0
                       else "riding" if p.board >= 0 else "waiting")
    assert all(fate[i] == "waiting" for i in queued) and all(fate[i] == "riding" for i in riding)
    assert sum(v == "waiting" for v in fate.values()) == len(queued)
    assert sum(v == "riding" for v in fate.values()) == len(riding)


def car_events(last_step: int):
    return st.builds(
        lambda kind, car, start, dur: FaultEvent(kind=kind, car=car, start_s=start, duration_s=dur),
        st.sampled_from(CAR_FAULTS), st.integers(0, 2), st.integers(0, last_step).map(lambda s: 2.0 * s),
        st.one_of(st.none(), st.integers(1, 120).map(lambda s: 2.0 * s)))


car_event = car_events(280)
recall_event = st.builds(lambda start, dur, floor: FaultEvent(kind="fire_recall", start_s=start,
                                                              duration_s=dur, floor=floor),
                         st.integers(0, 140).map(lambda s: 2.0 * s), st.integers(1, 60).map(lambda s: 2.0 * s),
                         st.integers(0, 9))


def _schedule(events: list[FaultEvent], exclusive: bool = False) -> FaultSchedule:
    """Drop events that overlap an earlier one of the same car (or, `exclusive`, any car fault:
    at most one car down at a time), so any drawn list is a valid scenario."""
    kept, spans = [], []
    for e in sorted(events, key=lambda e: e.start_s):
        a, b = e.steps(2.0)
        b = 10**9 if b is None else b
        clash = [s for s in spans if s[0] == e.car or (exclusive and e.car is not None and s[0] is not None)]
        if any(a < s[2] and s[1] < b for s in clash):
            continue
        kept.append(e)
        spans.append((e.car, a, b))
    return FaultSchedule(events=tuple(kept))


# -- the building ----------------------------------------------------------------------------------
@settings(max_examples=60 if not THOROUGH else 500, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(events=st.lists(st.one_of(car_event, recall_event), max_size=6),
       seed=st.integers(0, 10**6), boarding=st.sampled_from([0.0, 0.7, 2.0, 5.0]),
       pattern=st.sampled_from(["morning_rush", "evening_rush", "lunch_time"]),
       policy=st.sampled_from(["random", "etd", "nearest"]))
def test_conservation_and_mode_rules_in_every_faulted_episode(events, seed, boarding, pattern, policy):
    config = make_config({"boarding_s_per_passenger": boarding, "episode_steps": 150})
    b = Building(config, pattern, faults=_schedule(events))
    state = b.reset(seed)
    rng = np.random.default_rng(seed)
    disp = ETDDispatcher(config) if policy == "etd" else NearestCarDispatcher(config)
    for _ in range(config.episode_steps):
        targets = (list(rng.integers(0, config.n_floors, len(b.cars))) if policy == "random"
                   else disp.decide(state))
        before = [(car.tick, car.mode, [p.pid for p in car.riders]) for car in b.cars]
        b.step(targets)
        _conserved(b)
        for car, (tick, mode, riders) in zip(b.cars, before):
            assert len(car.riders) <= config.capacity
            assert 0 <= car.tick <= (config.n_floors - 1) * b.tpf
            assert abs(car.tick - tick) <= 1
            now = [p.pid for p in car.riders]
            if mode == "stuck":  # a stuck car does not move, and its riders stay aboard
                assert car.tick == tick and now == riders
            if mode not in ("normal",):  # a car not in normal service boards nobody from the hall
                assert set(now) <= set(riders)
        state = b.state()
        if b.recall_floor >= 0:  # Phase I: no hall call is lit, nobody waits
            assert b.counts()["waiting"] == 0 and not any(state.hall_up + state.hall_down)
    drain_building(b, lambda s: disp.decide(s) if policy != "random" else [0] * len(s.cars))
    _conserved(b)


def test_a_stuck_car_keeps_its_riders_counted_as_riding_until_the_repair():
    faults = FaultSchedule(events=(FaultEvent(kind="stuck", car=0, start_s=20, duration_s=60),))
    b = Building(CONFIG, "morning_rush", faults=faults)
    s = b.reset(1)
    etd = ETDDispatcher(CONFIG)
    while b.t < 10:
        b.step(etd.decide(s))
        s = b.state()
    car = b.cars[0]
    assert car.mode == "stuck" and s.cars[0].mode == "stuck" and not s.cars[0].doors_open
    riders, tick = [p.pid for p in car.riders], car.tick
    while b.t < 40:
        b.step([9, 9, 9])
        assert car.tick == tick and [p.pid for p in car.riders] == riders
        assert b.counts()["riding"] >= len(riders)
    assert car.mode == "normal"  # repaired at 80 s: back in service, riders still aboard
    assert [p.pid for p in car.riders] == riders


def test_fire_recall_cancels_then_refuses_hall_calls_and_sends_every_car_to_the_floor():
    faults = FaultSchedule(events=(FaultEvent(kind="fire_recall", start_s=100, duration_s=120, floor=0),
                                   FaultEvent(kind="stuck", car=2, start_s=90, duration_s=400)))
    b = Building(CONFIG, "morning_rush", faults=faults)
    s = b.reset(4)
    etd = ETDDispatcher(CONFIG)
    while b.t < 50:
        b.step(etd.decide(s))
        s = b.state()
    assert s.fire_recall and s.recall_floor == 0
    assert not any(s.hall_up) and not any(s.hall_down) and sum(s.waiting) == 0
    assert [c.mode for c in s.cars] == ["fire_recall", "fire_recall", "stuck"]  # a stuck car stays
    refused = b.counts()["refused"]
    assert refused > 0  # those waiting at 100 s: cancelled, counted
    while b.t < 105:
        b.step(etd.decide(s))
        s = b.state()
    assert b.counts()["refused"] > refused  # arrivals during the recall are refused at once
    for car in b.cars[:2]:
        assert car.tick == 0 and not car.riders and car.doors  # at the floor, emptied, doors open
    assert b.counts()["waiting"] == 0
    while b.t < 115:
        b.step(etd.decide(s))
        s = b.state()
    assert not s.fire_recall and [c.mode for c in s.cars][:2] == ["normal", "normal"]
    _conserved(b)


def test_out_of_service_delivers_its_riders_then_parks_and_boards_nobody():
    faults = FaultSchedule(events=(FaultEvent(kind="out_of_service", car=0, start_s=8),))
    b = Building(CONFIG, "morning_rush", faults=faults)
    s = b.reset(2)
    etd = ETDDispatcher(CONFIG)
    for _ in range(120):
        b.step(etd.decide(s))
        s = b.state()
        assert s.cars[0].mode == ("out_of_service" if b.t >= 4 else "normal")
    assert not b.cars[0].riders and not b.cars[0].doors and b.overridden == [0]
    _conserved(b)


def test_boarding_time_per_passenger_holds_the_doors_while_the_queue_boards():
    config = make_config({"boarding_s_per_passenger": 1.0, "n_elevators": 1})  # 2 a 2 s step
    b = Building(config, "quiet")
    b.reset(0)
    from liftshield.sim.building import Passenger
    from liftshield.sim.state import UP
    for i in range(5):
        p = Passenger(i, 0, 5, 0)
        b.passengers.append(p)
        b.queues[0][UP].append(p)
    boarded = []
    for _ in range(4):
        boarded.append(b.step([0]).boarded)
    assert boarded[:3] == [2, 2, 1]  # car 0 holds its doors until the fifth has boarded
    instant = Building(make_config({"n_elevators": 1}), "quiet")
    instant.reset(0)
    for i in range(5):
        p = Passenger(i, 0, 5, 0)
        instant.passengers.append(p)
        instant.queues[0][UP].append(p)
    assert instant.step([0]).boarded == 5  # the default: the whole queue in one step


def test_random_faults_are_a_function_of_the_seed_alone_and_leave_the_arrivals_alone():
    rates = FaultRates(per_car_hour=30, mean_repair_s=60)
    a = random_schedule(rates, 3, 2.0, 300, 7)
    assert a == random_schedule(rates, 3, 2.0, 300, 7) and a != random_schedule(rates, 3, 2.0, 300, 8)
    assert a.events and a.check(10, 3, 2.0) is a  # no car has two faults at once
    config = make_config({"faults": rates.model_dump()})
    plain, faulted = Building(CONFIG, "lunch_time"), Building(config, "lunch_time")
    plain.reset(7)
    faulted.reset(7)
    for _ in range(300):
        plain.step([0, 0, 0])
        faulted.step([0, 0, 0])
    assert [(p.origin, p.dest, p.arrival) for p in plain.passengers] == \
        [(p.origin, p.dest, p.arrival) for p in faulted.passengers]


@pytest.mark.parametrize("text, message", [
    ('{"events": [{"kind": "stuck", "car": 3, "start_s": 0}]}', "car 3 does not exist"),
    ('{"events": [{"kind": "stuck", "start_s": 0}]}', "needs a car"),
    ('{"events": [{"kind": "melt", "car": 0, "start_s": 0}]}', "events.0.kind"),
    ('{"events": [{"kind": "fire_recall", "start_s": 0, "floor": 12}]}', "floor 12 does not exist"),
    ('{"events": [{"kind": "stuck", "car": 0, "start_s": 0, "duration_s": 50},'
     ' {"kind": "door_hold", "car": 0, "start_s": 40}]}', "overlaps events.0"),
    ('{"events": [{"kind": "stuck", "car": 0, "start_s": -1}]}', "events.0.start_s"),
    ('{"events": ', "not JSON"),
])
def test_a_bad_fault_scenario_exits_2_naming_what_is_wrong(tmp_path, text, message):
    path = tmp_path / "faults.json"
    path.write_text(text)
    with pytest.raises(FaultError, match=None):
        load_faults(path).check(10, 3, 2.0)
    out = subprocess.run([sys.executable, "-m", "liftshield.cli", "eval", "--policy", "nearest",
                          "--episodes", "1", "--faults", str(path)], capture_output=True, text=True)
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_an_oversized_fault_scenario_is_refused_before_parsing(tmp_path):
    path = tmp_path / "big.json"
    path.write_text(" " * (300 * 1024))
    with pytest.raises(FaultError, match="at most"):
        load_faults(path)


# -- the wire and the observation ------------------------------------------------------------------
def test_the_state_carries_each_cars_mode_and_old_messages_still_parse():
    faults = FaultSchedule(events=(FaultEvent(kind="door_hold", car=1, start_s=0),))
    b = Building(CONFIG, "quiet", faults=faults)
    state = b.reset(0)
    payload = P.state_to_payload(state)
    assert [c["mode"] for c in payload["cars"]] == ["normal", "door_hold", "normal"]
    assert P.payload_to_state(P.StatePayload.model_validate(payload, strict=False)) == state
    for c in payload["cars"]:
        del c["mode"]
    del payload["recall_floor"]
    old = P.payload_to_state(P.StatePayload.model_validate(payload, strict=False))
    assert all(c.mode == "normal" for c in old.cars) and old.recall_floor == -1
    payload["cars"][0]["mode"] = "teleport"
    with pytest.raises(Exception):
        P.StatePayload.model_validate(payload, strict=False)


def test_a_car_not_in_service_reads_as_full_to_the_others_and_the_layout_keeps_its_shape():
    faults = FaultSchedule(events=(FaultEvent(kind="stuck", car=2, start_s=0),))
    b = Building(CONFIG, "quiet", faults=faults)
    state = b.reset(0)
    obs = encode(state, np.zeros(4, np.float32))
    assert obs.shape == (3, obs_dim(10, 3))
    nf = 10
    other0 = (4 + nf) + 2 * nf  # car 0's row: others are cars 1 then 2
    assert obs[0, other0 + 4 + 2] == 1.0 and obs[0, other0 + 2] == 0.0  # car 2 full, car 1 empty
    assert obs[2, 3] == 0.0  # its own row keeps its true load
    assert Observer(CONFIG, 2).observe(state).shape == (3, obs_dim(10, 3, 2))


def test_the_shipped_model_still_decides_on_a_faulted_building():
    from pathlib import Path
    from liftshield.controller.onnx_policy import OnnxPolicy
    model = Path(__file__).resolve().parents[1] / "models" / "default.onnx"
    policy = OnnxPolicy(model, CONFIG)
    faults = FaultSchedule(events=(FaultEvent(kind="stuck", car=0, start_s=10, duration_s=100),))
    b = Building(CONFIG, "morning_rush", faults=faults)
    s = b.reset(3)
    for _ in range(80):
        t = policy.decide(s)
        assert len(t) == 3 and all(0 <= int(f) < 10 for f in t)
        b.step([int(f) for f in t])
        s = b.state()
    _conserved(b)


# -- the shield --------------------------------------------------------------------------------------
def test_commitments_move_off_a_car_the_moment_it_leaves_service():
    # Car 0 parks at the lobby, a call at floor 9 waits; the shield commits a car to it, then
    # that car is stuck: in the very next decision the commitment is on a car in service.
    config = CONFIG
    from tests.shield_harness import Scripted
    policy = Scripted([[0, 0, 0]])
    for victim in range(3):
        shielded = ShieldedDispatcher(policy, config)
        b = Building(config, "evening_rush")
        s = b.reset(5)
        shielded.reset(5)
        k = None
        while b.t < 200 and k is None:
            b.step(shielded.decide(s))
            s = b.state()
            k = next((x for x in shielded.shield.commitments() if x.car == victim), None)
        if k is None:
            continue
        b.faults = FaultSchedule(events=(FaultEvent(kind="stuck", car=victim, start_s=b.t * 2.0),))
        from liftshield.sim.faults import FaultPlan
        b._plan = FaultPlan(b.faults, 2.0)
        b._apply_faults()
        s = b.state()
        assert s.cars[victim].mode == "stuck"
        shielded.decide(s)
        assert all(x.car != victim for x in shielded.shield.commitments())
        promise = [r for r in shielded.last_decision.interventions if r.rule == "promise"]
        assert len(promise) == 1 and "2 of 3 cars in service" in promise[0].reason
        return
    pytest.fail("no commitment was ever made to be moved")


def test_the_degraded_promise_is_derived_and_suspended_in_a_fire_recall():
    p = derive_promise(CONFIG)
    assert standing(p, 3).max_wait_s == 120 and standing(p, 3).in_scope
    two = standing(p, 2)
    assert two.max_wait_s == 120 + 56 + 8 and "envelope x 2/3" in two.reason
    assert not two.in_scope  # the standard morning rate 0.45 > 0.45 x 2/3
    quiet = make_config({"traffic": {"morning_rush": 0.3, "evening_rush": 0.3, "lunch_time": 0.2,
                                     "quiet": 0.15}})
    assert standing(derive_promise(quiet), 2).in_scope
    assert standing(p, 0).suspended and standing(p, 3, fire_recall=True).suspended
    assert "suspended" in standing(p, 3, True).summary()


# S1-S6 with drawn fault schedules, at the envelope's rates scaled by (n-1)/n and at most one car
# down at a time (where the degraded promise is in scope), plus an optional fire recall.
FAULT_POLICIES = ["etd", *ADVERSARIES]
STEPS = 300 if THOROUGH else 150  # CI: half an episode, then the drain (lean); thorough: whole ones
SCALED = make_config({"traffic": {
    "morning_rush": 0.30, "evening_rush": 0.30, "lunch_time": 0.20, "quiet": 0.16}})


@settings(max_examples=25 if not THOROUGH else 300, deadline=None, derandomize=not THOROUGH,
          database=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=st.lists(car_events(140), max_size=3), recall=st.one_of(st.none(), recall_event),
       policy=st.sampled_from(FAULT_POLICIES), seed=st.integers(0, 10**6),
       pattern=st.sampled_from(["morning_rush", "evening_rush", "lunch_time", "quiet"]))
def test_shield_keeps_s1_to_s6_with_drawn_fault_schedules_against_the_degraded_bound(
        events, recall, policy, seed, pattern):
    config = SCALED
    schedule = _schedule(events + ([recall] if recall else []), exclusive=True)
    b = Building(config, pattern, faults=schedule)
    inner = ETDDispatcher(config) if policy == "etd" else ADVERSARIES[policy](config)
    shielded = ShieldedDispatcher(inner, config)
    shield = shielded.shield
    state = b.reset(seed)
    shielded.reset(seed)
    assert shield.promise.in_scope and standing(shield.promise, 2).in_scope
    mode_records = 0

    def decide(s):
        nonlocal mode_records
        try:
            proposed = inner.decide(s)
        except Exception:  # noqa: BLE001
            proposed = None
        targets = shielded.decide_with(s, proposed)
        d = shielded.last_decision
        # S1: one valid floor per car, whatever was proposed.
        assert len(targets) == len(s.cars) and all(type(t) is int and 0 <= t < s.n_floors for t in targets)
        # S4: a decision without per-car records passes a valid proposal unchanged, for every
        # car in normal service (the building drives the others whatever the command says).
        if not any(r.car >= 0 for r in d.interventions) and isinstance(proposed, list) \
                and all(type(f) is int and 0 <= f < s.n_floors for f in proposed) and len(proposed) == len(s.cars):
            assert all(t == f for t, f, c in zip(targets, proposed, s.cars) if c.mode == "normal")
        # S3 (faults): no commitment is held by a car not in normal service.
        out = {i for i, c in enumerate(s.cars) if c.mode != "normal"}
        assert not any(k.car in out for k in shield.commitments())
        mode_records += sum(1 for r in d.interventions if r.rule == "mode")
        return targets

    for _ in range(STEPS):
        b.step(decide(state))
        _conserved(b)  # S5: conservation and capacity at every step
        assert all(len(car.riders) <= config.capacity for car in b.cars)
        state = b.state()
    drain_building(b, decide)
    _conserved(b)
    # S6: every switch recorded exactly once.
    assert mode_records == shield.switches
    # S2: no passenger waited beyond the bound standing during their wait.
    verdict = judge_waits(b, shield.promise)
    assert verdict["over_promise"] == 0, (verdict, schedule, policy, seed, pattern)


def test_the_ledger_judge_uses_the_bound_that_stood_during_each_wait():
    from liftshield.sim.building import Passenger
    p = derive_promise(CONFIG)
    b = Building(CONFIG, "quiet")
    b.reset(0)
    b.t = 400
    b.service_changes = [(0, 3, False), (100, 2, False), (200, 3, False), (300, 3, True), (320, 3, False)]

    def passenger(arrival, board=-1, left=-1):
        q = Passenger(len(b.passengers), 0, 5, arrival)
        q.board, q.left = board, left
        b.passengers.append(q)

    passenger(0, 61)      # 122 s, all cars in service: over 120 s
    passenger(10, 60)     # 100 s: kept
    passenger(90, 170)    # 160 s across the loss: within 184 s
    passenger(150, 250)   # 200 s, partly with 2 cars: over 184 s
    passenger(290, 310)   # overlaps the recall: suspended
    passenger(305, -1, 305)  # refused: suspended
    v = judge_waits(b, p)
    assert v == {"judged": 4, "over_promise": 2, "suspended": 2, "worst_judged_wait_s": 200.0}


def test_the_fault_suite_has_teeth_unshielded_an_adversary_breaks_the_degraded_bound():
    faults = FaultSchedule(events=(FaultEvent(kind="stuck", car=0, start_s=60, duration_s=120),))
    b = Building(SCALED, "morning_rush", faults=faults)
    s = b.reset(11)
    adversary = ADVERSARIES["always_top"](SCALED)
    for _ in range(STEPS):
        b.step(adversary.decide(s))
        s = b.state()
    drain_building(b, lambda s: [9] * len(s.cars), 300)
    assert judge_waits(b, derive_promise(SCALED))["over_promise"] > 0
