"""The wire protocol without zenoh: what a building sends validates, and every bad message is
refused with its reason (never applied, never an exception of another kind)."""

import json

import pytest

from liftshield.controller import protocol as P
from liftshield.sim import limits as L
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig

CONFIG = BuildingConfig()


def state_msg(seq: int = 1, building_id: str = "b1", steps: int = 40) -> dict:
    b = Building(CONFIG, "morning_rush")
    b.reset(3)
    for _ in range(steps):
        b.step([5, 2, 9])
    return {"schema_version": P.SCHEMA_VERSION, "kind": "state", "building_id": building_id,
            "run_id": "r1", "seq": seq, "episode": 0, "seed": 3, "deadline_ms": 500.0,
            "config": CONFIG.model_dump(mode="json"), "state": P.state_to_payload(b.state())}, b


def command(targets=(1, 2, 3), seq: int = 1, **over) -> dict:
    msg = {"schema_version": P.SCHEMA_VERSION, "kind": "command", "building_id": "b1",
           "run_id": "r1", "seq": seq, "targets": list(targets), "mode": "policy", "model_id": "m"}
    msg.update(over)
    return msg


def raw(d) -> bytes:
    return json.dumps(d).encode()


def test_state_round_trip_is_exact():
    msg, building = state_msg()
    decoded = P.decode_state(raw(msg), "b1")
    assert P.check_state(decoded, CONFIG) == building.state()


def test_building_payload_validates_as_the_model():
    from liftshield.controller.building_node import BuildingNode

    # the building builds its payload as a dict for speed: it must be a valid StateMsg
    node = BuildingNode.__new__(BuildingNode)
    node.id, node.run_id, node.seq, node.episode = "b1", "r1", 7, 0
    node.config, node._config_dump = CONFIG, CONFIG.model_dump(mode="json")
    from liftshield.controller.building_node import BuildingOptions

    node.opt = BuildingOptions(speed=None)
    _, b = state_msg()
    msg = P.decode_state(node._state_payload(b.state(), 3), "b1")
    assert msg.seq == 7 and P.check_state(msg, CONFIG) == b.state()


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: b"{not json", "malformed"),
    (lambda m: b"[1, 2]", "malformed"),
    (lambda m: b"[" * 50_000, "malformed"),  # nesting deep enough to blow the parser's stack
    (lambda m: raw({**m, "schema_version": 2}), "schema"),
    (lambda m: raw({**m, "schema_version": True}), "schema"),
    (lambda m: raw({**m, "building_id": "b2"}), "building_id"),
    (lambda m: raw({**m, "seq": 1.0}), "invalid"),
    (lambda m: raw({**m, "seq": 0}), "out_of_range"),
    (lambda m: raw({**m, "surprise": 1}), "invalid"),
    (lambda m: raw({**m, "padding": "x" * (P.MAX_PAYLOAD_BYTES + 1)}), "oversized"),
    (lambda m: raw(m).replace(b'"time_s": 80.0', b'"time_s": NaN'), "invalid"),
    (lambda m: raw(m).replace(b'"time_s": 80.0', b'"time_s": Infinity'), "invalid"),
])
def test_bad_state_messages_are_rejected_with_their_reason(mutate, reason):
    msg, _ = state_msg()
    with pytest.raises(P.Rejected) as err:
        P.decode_state(mutate(msg), "b1")
    assert err.value.reason == reason


def _with_state(**changes):
    msg, _ = state_msg()
    msg["state"] = {**msg["state"], **changes}
    return msg


def _with_car(i, **changes):
    msg, _ = state_msg()
    cars = [dict(c) for c in msg["state"]["cars"]]
    cars[i].update(changes)
    msg["state"] = {**msg["state"], "cars": cars}
    return msg


@pytest.mark.parametrize("msg, reason", [
    (lambda: _with_state(cars=state_msg()[0]["state"]["cars"][:2]), "car_count"),
    (lambda: _with_state(hall_up=[False] * 9), "invalid"),
    (lambda: _with_state(n_floors=12), "invalid"),
    (lambda: _with_car(0, position=9.5), "out_of_range"),
    (lambda: _with_car(1, load=9), "out_of_range"),
    (lambda: _with_car(2, car_calls=[False] * 11), "invalid"),
    (lambda: _with_state(time_s=3.0), "invalid"),
])
def test_states_that_disagree_with_the_building_are_rejected(msg, reason):
    decoded = P.decode_state(raw(msg()), "b1")
    with pytest.raises(P.Rejected) as err:
        P.check_state(decoded, CONFIG)
    assert err.value.reason == reason


def test_bad_direction_and_types_fail_validation():
    for car in ({"direction": 2}, {"doors_open": 1}, {"load": 1.5}):
        with pytest.raises(P.Rejected) as err:
            P.decode_state(raw(_with_car(0, **car)), "b1")
        assert err.value.reason == "invalid", car


def test_commands_are_checked_against_the_building():
    assert P.decode_command(raw(command()), "b1", CONFIG).targets == [1, 2, 3]
    cases = [
        (raw(command(targets=(1, 2))), "car_count"),
        (raw(command(targets=(1, 2, 10))), "out_of_range"),
        (raw(command(targets=(1, 2, -1))), "out_of_range"),
        (raw(command(targets=(1, 2, 3.0))), "invalid"),
        (raw(command(targets=(1, 2, True))), "invalid"),
        (raw(command(targets=(1, 2, None))), "invalid"),
        (raw(command(interventions=-1)), "out_of_range"),
        (raw(command(seq=10 ** 400)), "out_of_range"),
        (raw(command(building_id="other")), "building_id"),
        (raw(command(schema_version=0)), "schema"),
        (raw(command()).replace(b'"decision_us"', b'"x"') + b"}", "malformed"),
        (raw(command()).replace(b'"seq": 1', b'"seq": NaN'), "invalid"),
        (b"\xff\xfe", "malformed"),
    ]
    for payload, reason in cases:
        with pytest.raises(P.Rejected) as err:
            P.decode_command(payload, "b1", CONFIG)
        assert err.value.reason == reason, payload[:80]


def test_keys_and_ids():
    assert P.key("tower-3", P.STATUS) == "liftshield/tower-3/controller/status"
    assert P.building_of("liftshield/tower-3/state") == "tower-3"
    assert P.building_of("other/tower-3/state") is None
    for bad in ("", "a/b", "*", "a b", "x" * 65):
        with pytest.raises(ValueError):
            P.check_building_id(bad)
    assert set(P.REASONS) >= {"stale", "duplicate", "late", "future", "oversized"}


def _with_config(**changes):
    msg, _ = state_msg()
    msg["config"] = {**msg["config"], **changes}
    return msg


@pytest.mark.parametrize("msg", [
    lambda: _with_state(step=10 ** 400),  # was an internal error (int too large for a float)
    lambda: {**state_msg()[0], "seq": 10 ** 400},
    lambda: {**state_msg()[0], "seq": L.MAX_COUNT + 1},
    lambda: {**state_msg()[0], "episode": -1},
    lambda: {**state_msg()[0], "seed": 2 ** 64},
    lambda: {**state_msg()[0], "deadline_ms": 1e12},
    lambda: _with_state(waiting=[300_000] * 10),  # stalled the controller 9.2 s on main
    lambda: _with_state(waiting=[L.MAX_WAITING_PER_FLOOR + 1] + [0] * 9),
    lambda: _with_state(waiting=[-1] + [0] * 9),
    lambda: _with_state(capacity=10 ** 8),  # with load 10^8: 24 GB on main
    lambda: _with_car(0, load=10 ** 8),
    lambda: _with_car(0, position=-0.5),
    lambda: _with_state(wait_up=[1e300] * 10),
    lambda: _with_state(time_s=1e300),
    lambda: _with_state(step_s=1e-300),
    lambda: _with_state(registered_up=[2 ** 60] * 10),
    lambda: _with_state(hall_up=[False] * (L.MAX_FLOORS + 1)),
])
def test_every_number_out_of_its_bounds_is_refused_before_any_work(msg):
    with pytest.raises(P.Rejected) as err:
        P.decode_state(raw(msg()), "b1")
    assert err.value.reason == "out_of_range", err.value.detail


def test_a_config_out_of_its_bounds_is_refused():
    from liftshield.sim.config import ConfigError, make_config

    for field, value in (("capacity", 10 ** 8), ("step_s", 1e-9), ("n_floors", 10 ** 6),
                         ("dwell_steps", 10 ** 9), ("speed_floors_per_step", 1e-9),
                         ("episode_steps", 10 ** 12)):
        with pytest.raises(ConfigError, match=field):
            make_config({**CONFIG.model_dump(), field: value})
    with pytest.raises(ConfigError, match="morning_rush"):
        make_config({**CONFIG.model_dump(), "traffic": {"morning_rush": 1e6}})


def test_kiosk_counts_may_not_jump_within_an_episode():
    msg, building = state_msg()
    s1 = P.check_state(P.decode_state(raw(msg), "b1"), CONFIG)
    building.step([1, 2, 3])
    s2 = building.state()
    P.check_progress(s1, s2)  # the real next step passes
    import dataclasses

    jump = dataclasses.replace(s2, registered_up=(s1.registered_up[0] + 10 ** 9,) + s2.registered_up[1:])
    back = dataclasses.replace(s2, registered_down=(s1.registered_down[0] - 1,) + s2.registered_down[1:])
    for bad, reason in ((jump, "out_of_range"), (back, "out_of_range"), (s1, "stale")):
        with pytest.raises(P.Rejected) as err:
            P.check_progress(s1, bad)
        assert err.value.reason == reason


def test_the_largest_building_fits_the_payload_limit():
    big = BuildingConfig(n_floors=L.MAX_FLOORS, n_elevators=L.MAX_CARS)
    b = Building(big, "morning_rush")
    b.reset(0)
    body = {"schema_version": 1, "kind": "state", "building_id": "b" * 64, "run_id": "r" * 64,
            "seq": L.MAX_COUNT, "episode": 0, "seed": 0, "deadline_ms": 500.0,
            "config": big.model_dump(mode="json"), "state": P.state_to_payload(b.state())}
    assert len(raw(body)) <= P.MAX_PAYLOAD_BYTES


def test_the_throttle_passes_a_burst_then_says_how_many_it_held_back(monkeypatch):
    from liftshield.controller import telemetry

    now = [100.0]
    monkeypatch.setattr(telemetry.time, "monotonic", lambda: now[0])
    t = telemetry.Throttle(per_s=1.0, burst=3)
    assert [t.allow("k") for _ in range(5)] == [0, 0, 0, None, None]
    assert t.allow("other") == 0  # keys are throttled apart
    now[0] += 1.0
    assert t.allow("k") == 2 and t.allow("k") is None and t.suppressed == 3
