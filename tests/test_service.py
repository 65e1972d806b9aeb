"""The building and controller nodes over real zenoh sessions on loopback (in one process, so the
counters can be read directly): every bad input refused and counted, several buildings served."""

import json
import queue
import threading
import time

import pytest
import zenoh

from liftshield.controller import protocol as P
from liftshield.controller.building_node import BuildingNode, BuildingOptions
from liftshield.controller.controller_node import ControllerNode
from liftshield.controller.demo import deployed_in_process
from liftshield.controller.policy_source import PolicySource, default_model
from liftshield.controller.session import free_port, open_session, zenoh_config
from liftshield.evaluation import RECORD_META
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig

CONFIG = BuildingConfig()


def wait_until(predicate, timeout: float = 5.0) -> bool:
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.fixture
def sessions():
    """Open up to four peers on loopback, all connected to the first (which listens)."""
    port = free_port()
    opened = []

    def peer():
        first = not opened
        conf = zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]) if first else \
            zenoh_config(connect=[f"tcp/127.0.0.1:{port}"])
        opened.append(open_session(conf))
        return opened[-1]

    yield peer
    for s in reversed(opened):
        s.close()


def state_bytes(seq: int, building_id: str = "t1", run_id: str = "r1", steps: int = 20,
                **state_changes) -> bytes:
    b = Building(CONFIG, "morning_rush")
    b.reset(1)
    for _ in range(steps):
        b.step([4, 0, 8])
    state = {**P.state_to_payload(b.state()), **state_changes}
    return json.dumps({"schema_version": 1, "kind": "state", "building_id": building_id,
                       "run_id": run_id, "seq": seq, "episode": 0, "seed": 1, "deadline_ms": 500.0,
                       "config": CONFIG.model_dump(mode="json"), "state": state}).encode()


def grant(session, node: ControllerNode, bid: str, run_id: str = "r1", seq: int = 5) -> None:
    """Play the building's side of the lease: grant it to `node` (who then answers run_id)."""
    lease = session.declare_publisher(P.key(bid, P.LEASE))
    assert wait_until(lambda: lease.matching_status.matching)
    lease.put(P.encode(P.LeaseMsg(building_id=bid, run_id=run_id, seq=seq,
                                  controller_id=node.id, epoch=1, expires_s=1.0)))
    assert wait_until(lambda: node.buildings[bid].lease.holds)


def test_controller_refuses_every_bad_state_and_keeps_serving(sessions):
    server, client = sessions(), sessions()
    node = ControllerNode(server, PolicySource("etd"), ["t1"])
    worker = node.start()
    commands: queue.Queue = queue.Queue()
    client.declare_subscriber("liftshield/t1/command", lambda s: commands.put(s.payload.to_bytes()))
    pub = client.declare_publisher("liftshield/t1/state")
    try:
        assert wait_until(lambda: pub.matching_status.matching)
        grant(client, node, "t1")
        good = json.loads(state_bytes(5))
        cars = good["state"]["cars"]
        bad = [
            (b"{oops", "malformed"),
            (state_bytes(5).replace(b'"schema_version": 1', b'"schema_version": 9'), "schema"),
            (state_bytes(5, building_id="t2"), "building_id"),
            (state_bytes(5, cars=cars[:2]), "car_count"),
            (state_bytes(5).replace(b'"time_s": 40.0', b'"time_s": NaN'), "invalid"),
            (state_bytes(5, cars=[{**cars[0], "position": 42.0}, *cars[1:]]), "out_of_range"),
            (state_bytes(5, padding="x" * P.MAX_PAYLOAD_BYTES), "oversized"),
            (b"[" * 50_000, "malformed"),
            (state_bytes(5).replace(b'"n_floors": 10', b'"n_floors": -10', 1), "invalid"),
        ]
        for payload, reason in bad:
            before = node.rejected[reason]
            pub.put(payload)
            assert wait_until(lambda: node.rejected[reason] == before + 1), (reason, str(dict(node.rejected)))
        pub.put(state_bytes(5))  # a good one is still answered
        reply = P.CommandMsg.model_validate_json(commands.get(timeout=5))
        assert reply.seq == 5 and reply.run_id == "r1" and len(reply.targets) == 3
        assert reply.controller_id == node.id and reply.epoch == 1
        for payload, reason in [(state_bytes(5), "duplicate"), (state_bytes(3), "stale")]:
            pub.put(payload)
            assert wait_until(lambda: node.rejected[reason] == 1), reason
        pub.put(state_bytes(6, steps=21))  # the next step (a step must advance within an episode)
        assert P.CommandMsg.model_validate_json(commands.get(timeout=5)).seq == 6
        # A state of a run the building has not named must not reset what the controller
        # remembers of this one.
        pub.put(state_bytes(1, run_id="spoof"))
        assert wait_until(lambda: node.rejected["unknown_run"] == 1)
        assert node.buildings["t1"].run_id == "r1" and node.buildings["t1"].last_seq == 6
        assert commands.empty()  # nothing was answered but the two good states
        replies = list(client.get("liftshield/t1/controller/status", timeout=5.0))
        status = json.loads(replies[0].ok.payload.to_bytes())
        assert status["commands"] == 2 and status["last_seq"] == 6
        assert status["rejected"] == {"malformed": 2, "schema": 1, "building_id": 1, "car_count": 1,
                                      "invalid": 2, "out_of_range": 1, "oversized": 1,
                                      "duplicate": 1, "stale": 1, "unknown_run": 1}
        assert status["role"] == "holder" and status["shield_resets"] == 1
        assert status["internal_errors"] == 0
    finally:
        node.stop()
        worker.join(5)


def test_controller_refuses_a_building_its_model_does_not_fit(sessions):
    model = default_model()
    if model is None:
        pytest.skip("no models/default.onnx yet")
    server, client = sessions(), sessions()
    node = ControllerNode(server, PolicySource(str(model)), ["t1"])
    worker = node.start()
    pub = client.declare_publisher("liftshield/t1/state")
    try:
        assert wait_until(lambda: pub.matching_status.matching)
        grant(client, node, "t1", run_id="r", seq=1)
        big = BuildingConfig(n_floors=20, n_elevators=5)
        b = Building(big, "quiet")
        b.reset(0)
        pub.put(json.dumps({"schema_version": 1, "kind": "state", "building_id": "t1",
                            "run_id": "r", "seq": 1, "episode": 0, "seed": 0, "deadline_ms": 500.0,
                            "config": big.model_dump(mode="json"),
                            "state": P.state_to_payload(b.state())}).encode())
        assert wait_until(lambda: node.rejected["model_mismatch"] == 1)
        assert "does not match" in list(node.buildings["t1"].refused_configs.values())[0]
    finally:
        node.stop()
        worker.join(5)


class FakeController:
    """Answers each state by a per-step script of raw commands, from its own thread, under the
    lease it claims (the script's commands carry its controller id and epoch)."""

    def __init__(self, session, building_id: str, script):
        self.script, self.id = script, building_id
        self.states: queue.Queue = queue.Queue()
        self.epoch = 0
        self.token = session.liveliness().declare_token(P.key(building_id, P.TOKEN))
        self.lease_sub = session.declare_subscriber(
            P.key(building_id, P.LEASE), lambda s: setattr(self, "epoch", json.loads(
                s.payload.to_bytes())["epoch"]))
        self.claims = session.declare_publisher(P.key(building_id, P.LEASE_CLAIM))
        # BLOCK, not zenoh's default DROP: the script puts a 64 KiB payload and a good command
        # back to back, and on a loaded machine DROP can lose the good one in the send queue.
        self.pub = session.declare_publisher(P.key(building_id, P.COMMAND),
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self.sub = session.declare_subscriber(P.key(building_id, P.STATE),
                                              lambda s: self.states.put(s.payload.to_bytes()))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            try:
                msg = json.loads(self.states.get(timeout=0.1))
            except queue.Empty:
                continue
            while not self.epoch and not self.stop.is_set():  # the lease first
                self.claims.put(P.encode(P.LeaseClaimMsg(building_id=self.id, controller_id="fake")))
                time.sleep(0.02)
            msg["_epoch"] = self.epoch
            for payload in self.script(msg):
                self.pub.put(payload)


def cmd(msg, **over) -> bytes:
    body = {"schema_version": 1, "kind": "command", "building_id": msg["building_id"],
            "run_id": msg["run_id"], "seq": msg["seq"], "targets": [1, 5, 9], "mode": "policy",
            "model_id": "fake", "controller_id": "fake", "epoch": msg["_epoch"]}
    body.update(over)
    return json.dumps(body).encode()


def script(msg):
    k = msg["state"]["step"]
    good = cmd(msg)
    plan = {
        0: [b"not json", good],
        1: [cmd(msg, schema_version=2), good, good],  # the repeat is refused at the next step
        2: [cmd(msg, building_id="elsewhere"), good],
        3: [cmd(msg, targets=[1, 2]), good],
        4: [cmd(msg, targets=[1, 2, 10]), good],
        5: [cmd(msg, targets=[1, 2, 3.5]), good],
        6: [cmd(msg, seq=msg["seq"] + 5), good],
        7: [cmd(msg, run_id="someone-else"), good],
        8: [b"x" * (P.MAX_PAYLOAD_BYTES + 1), good],
        9: [b"{]"],  # only a bad one: local control, reason invalid
        10: [],  # nothing: local control at the deadline
        11: [cmd(msg, seq=msg["seq"] - 1), good],  # the answer to step 10, too late
        12: [cmd(msg, controller_id="intruder"), good],  # not the lease holder
        13: [cmd(msg, epoch=msg["_epoch"] + 1), good],  # not the lease's epoch
    }
    return plan.get(k, [good])


def test_building_refuses_every_bad_command_and_serves_itself(sessions):
    building_session, controller_session = sessions(), sessions()
    fake = FakeController(controller_session, "t2", script)
    opts = BuildingOptions(building_id="t2", steps=14, speed=None, deadline_s=0.3,
                           wait_controller_s=5.0)
    node = BuildingNode(building_session, CONFIG, opts)
    try:
        records = node.run()
    finally:
        fake.stop.set()
        fake.thread.join(5)
    assert dict(node.rejected) == {"malformed": 2, "schema": 1, "duplicate": 1, "building_id": 1,
                                   "car_count": 1, "out_of_range": 1, "invalid": 1, "future": 1,
                                   "unknown_run": 1, "oversized": 1, "late": 1,
                                   "not_holder": 1, "old_epoch": 1}
    assert dict(node.fallback) == {"invalid": 1, "timeout": 1}
    assert node.applied == 12 and records[0]["conserved"]
    assert records[0]["local_fallback_steps"] == 2 and records[0]["commands_applied"] == 12


def test_one_controller_serves_several_buildings_each_with_its_own_memory(sessions):
    controller_session = sessions()
    node = ControllerNode(controller_session, PolicySource("etd"), None)  # wildcard
    worker = node.start()
    seeds = {"east": 4, "west": 5, "north": 6}
    results, threads = {}, []
    for bid, seed in seeds.items():
        opts = BuildingOptions(building_id=bid, traffic=["lunch_time"], seeds=[seed], steps=None,
                               speed=None, deadline_s=5.0, wait_controller_s=10.0)
        b = BuildingNode(sessions(), CONFIG, opts)
        t = threading.Thread(target=lambda b=b, bid=bid: results.__setitem__(bid, (b, b.run())))
        threads.append(t)
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
    finally:
        node.stop()
        worker.join(5)
    assert set(results) == set(seeds) and set(node.buildings) == set(seeds)
    shields = {id(node.buildings[b].shield) for b in seeds}
    assert len(shields) == 3  # separate shield memory per building
    for bid, seed in seeds.items():
        b, records = results[bid]
        assert b.applied == CONFIG.episode_steps and not b.fallback, (bid, b.summary())
        # What the building applies is the controller's shield, then the gateway's: the same
        # composition in process. (Not one shield: the gateway sees the repaired targets, not
        # ETD's, and a rule that reads the proposal, such as the last able car's floor
        # commitment, can then leave a car plain where the controller ran it express.)
        expected = deployed_in_process(CONFIG, "etd", ["lunch_time"], [seed])[0]
        got = records[0]
        for k, v in expected.items():
            if k not in ("policy", *RECORD_META):
                assert got[k] == v, (bid, k)


class _Crashing:
    def __init__(self, config):
        self.calls = 0

    def reset(self, seed=0):
        pass

    def decide(self, state):
        self.calls += 1
        raise RuntimeError("onnxruntime fell over")


class _CrashingSource(PolicySource):
    def __init__(self):
        super().__init__("nearest")
        self.model_id = "crashing"

    def make(self, config):
        from liftshield.shield import ShieldedDispatcher

        policy = _Crashing(config)
        return policy, ShieldedDispatcher(policy, config)


def test_repeated_policy_errors_switch_to_fallback_and_say_why(sessions):
    controller_session, building_session, observer = sessions(), sessions(), sessions()
    events: queue.Queue = queue.Queue()
    observer.declare_subscriber("liftshield/rf/events", lambda s: events.put(s.payload.to_bytes()))
    node = ControllerNode(controller_session, _CrashingSource(), ["rf"])
    worker = node.start()
    opts = BuildingOptions(building_id="rf", steps=40, speed=None, deadline_s=5.0,
                           wait_controller_s=10.0)
    building = BuildingNode(building_session, CONFIG, opts)
    try:
        records = building.run()
    finally:
        node.stop()
        worker.join(5)
    served = node.buildings["rf"]
    assert served.policy_errors == 40 and served.mode == "fallback"
    # The shield covered every step: no local fallback at the building, nobody lost.
    assert building.applied == 40 and not building.fallback and records[0]["conserved"]
    got = []
    while not events.empty():
        got.append(json.loads(events.get()))
    changes = [e for e in got if e["event"] == "mode_change" and e["source"] == "controller"]
    assert changes and changes[0]["detail"]["mode"] == "fallback" and changes[0]["detail"]["reason"]
    assert records[0]["fallback_steps_total"] > 0  # the shield's fallback steps reach the building


def test_an_observer_subscribing_to_states_is_no_controller(sessions):
    """A dashboard (any observer) subscribes to `*/state`. Before, the building took that for a
    controller: its first state then waited `wait_controller_s` for a command nobody would send
    (a timeout step; in the demo, the zenoh run no longer equal to the in-process one). Now it
    waits for a controller's status queryable or token, and serves itself at once without one."""
    building_session, observer = sessions(), sessions()
    heard = []
    sub = observer.declare_subscriber(P.key("*", P.STATE), lambda s: heard.append(1))
    opts = BuildingOptions(building_id="t5", steps=5, speed=None, wait_controller_s=3.0)
    node = BuildingNode(building_session, CONFIG, opts)
    assert wait_until(lambda: node.subscribed)  # the observer's subscription is seen
    started = time.monotonic()
    records = node.run()
    elapsed = time.monotonic() - started
    # The states are in flight when run() returns (seen on a loaded CI machine: none had arrived
    # when the subscriber was undeclared at once): wait for them, bounded.
    wait_until(lambda: heard)
    sub.undeclare()
    assert dict(node.fallback) == {"no_controller": 5}, node.fallback  # no step waited it out
    assert elapsed < 3.0 + 1.5, elapsed  # the 3 s wait for a controller, no more
    assert heard and records[0]["conserved"]
    # A controller declares its status queryable at its start, by wildcard or by name: present.
    q = observer.declare_queryable(P.key("*", P.STATUS), lambda query: query.drop())
    sub = observer.declare_subscriber(P.key("*", P.STATE), lambda s: None)
    assert wait_until(node.controller_present)
    q.undeclare()
    sub.undeclare()
