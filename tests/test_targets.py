"""One target rule (sim/targets.py), and every user of it agrees: the building, the Gym and
PettingZoo adapters, the protocol's command check, the shield's validity rule and the controller's
unshielded policy source. One table of values, each user asked about each."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from liftshield.controller import protocol as P
from liftshield.controller.policy_source import Unshielded
from liftshield.shield.shield import Shield
from liftshield.sim.adapters import LiftGymEnv, LiftParallelEnv
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch import NearestCarDispatcher
from liftshield.sim.targets import check_target, target_floor

CONFIG = BuildingConfig()
OTHERS = [0, 0]  # cars 1 and 2 get valid targets; car 0 gets the value under test

# (value, the floor it means, or None when it is refused)
CASES = [
    (3, 3), (0, 0), (9, 9), (np.int64(3), 3), (np.int32(7), 7), (np.uint8(2), 2), (np.array(4), 4),
    (3.0, None), (np.float64(3.0), None), (np.float32(3.0), None), (2.5, None),
    (math.nan, None), (math.inf, None), (-math.inf, None),
    (True, None), (False, None), (np.True_, None), (np.array(True), None),
    (1 + 0j, None), (np.complex128(1 + 0j), None), (3 + 2j, None),
    (10, None), (-1, None), (2**80, None), (np.int64(-1), None),
    ("3", None), (b"3", None), (None, None), ([3], None), (np.array([3]), None), (object(), None),
]
IDS = [f"{type(v).__name__}:{v!r}"[:40] for v, _ in CASES]


def in_building(x):
    b = Building(CONFIG, "quiet")
    b.reset(0)
    b.step([x, *OTHERS])
    return b.cars[0].target // b.tpf


def in_gym(x):
    env = LiftGymEnv(CONFIG)
    env.reset(seed=0)
    env.step([x, *OTHERS])
    return env.env.building.cars[0].target // env.env.building.tpf


def in_pettingzoo(x):
    env = LiftParallelEnv(CONFIG)
    env.reset(seed=0)
    env.step({"elevator_0": x, "elevator_1": 0, "elevator_2": 0})
    return env.env.building.cars[0].target // env.env.building.tpf


def wire(x):
    """What a JSON encoder sends for x (a numpy scalar as its Python value), or None if it cannot."""
    x = x.item() if isinstance(x, (np.generic, np.ndarray)) and np.ndim(x) == 0 else x
    try:
        return json.dumps({"schema_version": P.SCHEMA_VERSION, "kind": "command", "building_id": "b1",
                           "run_id": "r1", "seq": 1, "targets": [x, *OTHERS], "mode": "policy",
                           "model_id": "m"}).encode()
    except (TypeError, ValueError):
        return None


def in_protocol(x):
    raw = wire(x)
    if raw is None:  # not representable on the wire: refused before it leaves the controller
        raise ValueError("not JSON")
    try:
        return P.decode_command(raw, "b1", CONFIG).targets[0]
    except P.Rejected as err:
        raise ValueError(str(err)) from None


def state():
    b = Building(CONFIG, "quiet")
    b.reset(0)
    for _ in range(5):
        b.step([0, 0, 0])
    return b.state()


def in_shield(x):
    d = Shield(CONFIG).filter(state(), [x, *OTHERS])
    if any(r.rule == "validity" and r.car == 0 for r in d.interventions):
        raise ValueError("repaired by the validity rule")
    return d.targets[0]


def in_policy_source(x):
    class Proposes:
        def reset(self, seed=0):
            pass

        def decide(self, s):
            return [x, 7, 8]  # cars 1 and 2: floors collective control would not pick here

    u = Unshielded(Proposes(), CONFIG)
    targets = u.decide(state())
    if targets[1:] != [7, 8] or not all(type(t) is int for t in targets):
        raise ValueError("replaced by collective control")
    return targets[0]


USERS = {"building": in_building, "gym": in_gym, "pettingzoo": in_pettingzoo,
         "protocol": in_protocol, "shield": in_shield, "policy_source": in_policy_source}


@pytest.mark.parametrize("user", USERS)
@pytest.mark.parametrize("value,floor", CASES, ids=IDS)
def test_every_user_applies_the_one_rule(user, value, floor):
    assert target_floor(value, CONFIG.n_floors)[0] == floor
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning (or any other) escapes
        if floor is None:
            with pytest.raises(ValueError):
                USERS[user](value)
        else:
            assert USERS[user](value) == floor


def test_check_target_names_who_and_why():
    with pytest.raises(ValueError, match=r"^car 2: target 3.0 is a float; floors are integers$"):
        check_target(3.0, 10, "car 2")
    with pytest.raises(ValueError, match=r"^elevator_1: target 10 is outside 0..9$"):
        check_target(10, 10, "elevator_1")
    assert check_target(np.int16(5), 10, "car 0") == 5 and type(check_target(np.int16(5), 10, "x")) is int


def test_a_hostile_repr_does_not_break_the_message():
    class Hostile:
        def __repr__(self):
            raise RuntimeError("no")

    floor, why = target_floor(Hostile(), 10)
    assert floor is None and "Hostile" in why


def test_nearest_car_dispatcher_targets_pass():  # the shield's fallback must satisfy the rule
    b = Building(CONFIG, "morning_rush")
    s = b.reset(1)
    d = NearestCarDispatcher(CONFIG)
    for _ in range(50):
        t = d.decide(s)
        assert all(target_floor(x, CONFIG.n_floors)[0] == x for x in t)
        b.step(t)
        s = b.state()
