"""What the controller checks before a deploy request changes anything, and how its stack rolls
back (deploy/rollout.py), in-process: every refusal names what failed; a swap keeps the shield's
memory; a rollback goes to the model before, then to ETD, and stops there."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
from prometheus_client import CollectorRegistry

from liftshield.cli import main
from liftshield.controller import protocol as P
from liftshield.controller.policy_source import PolicySource
from liftshield.deploy.monitors import RedFlagSettings
from liftshield.deploy.registry import Registry
from liftshield.deploy.rollout import Deployment, DeployMetrics
from liftshield.errors import UsageError
from liftshield.shield import ShieldedDispatcher
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "default.onnx"
pytestmark = pytest.mark.skipif(not SHIPPED.is_file(), reason="models/default.onnx not built")
CFG = BuildingConfig()


class FakeNode:
    """What Deployment uses of a ControllerNode: its buildings, id, events and model label."""

    def __init__(self, buildings):
        self.buildings, self.id, self.events = buildings, "ctl", []

    def _event(self, b, event, seq, detail):
        self.events.append((b.building_id, event, seq, detail))

    def _set_model(self, b, model_id):
        b.model_id = model_id


def served(bid: str, config: BuildingConfig = CFG):
    policy = PolicySource("etd").policy(config)
    return SimpleNamespace(building_id=bid, config=config, policy=policy, mode="policy", model_id="",
                           shield=ShieldedDispatcher(policy, config), context=None,
                           lease=SimpleNamespace(holds=True))


def deployment(reg: Registry, buildings: dict) -> Deployment:
    dep = Deployment(reg, PolicySource("nearest"), settings=RedFlagSettings())
    dep.node, dep.metrics = FakeNode(buildings), DeployMetrics(CollectorRegistry())
    for b in buildings.values():
        dep.source_for(b)
    return dep


def request(action: str, version: str = "", **kw) -> P.DeployRequestMsg:
    return P.DeployRequestMsg(building_id="A", request_id="req-0001", action=action, version=version, **kw)


def passing_evidence(reg: Registry, v: int) -> None:
    with reg.lock():
        reg.record_gate(v, "promote-test", {"verdict": "pass", "time": "now", "building": None}, "# pass\n")


@pytest.fixture
def reg(tmp_path) -> Registry:
    r = Registry(tmp_path / "reg")
    r.add(SHIPPED)
    return r


def test_every_refusal_names_what_failed(reg, tmp_path):
    from test_gate import top_floor_onnx

    dep = deployment(reg, {"A": served("A"), "S": served("S", BuildingConfig(n_floors=5, n_elevators=2))})
    refuse = {
        ("swap", "1", False, ""): "v1 has no gate evidence",
        ("swap", "1", True, ""): "an override needs a reason",
        ("swap", "9", False, ""): "unknown version 9",
        ("swap", "challenger", False, ""): "unknown alias 'challenger'",
        ("canary", "", False, ""): "names no version",
        ("shadow_off", "", False, ""): "no shadow runs",
        ("rollback", "", False, ""): None,  # the controller's --policy drove first: ETD is below it
    }
    for (action, version, override, reason), message in refuse.items():
        req = request(action, version, override=override, reason=reason)
        if message is None:
            dep._verify("A", req)
            continue
        with pytest.raises(UsageError, match=message):
            dep._verify("A", req)
    # an override with a reason is accepted and says so; a shadow needs no gate at all
    slot, note = dep._verify("A", request("swap", "1", override=True, reason="drill"))
    assert slot.version == 1 and note.startswith("OVERRIDE")
    assert dep._verify("A", request("shadow", "v1"))[0].label == "v1"
    passing_evidence(reg, 1)
    slot, note = dep._verify("A", request("swap", "1"))
    assert note == "" and slot.evidence.startswith("versions/1/evidence/promote-test")
    with pytest.raises(UsageError, match="building S is 5x2"):  # the shape of the live building
        dep._verify("S", P.DeployRequestMsg(building_id="S", request_id="req-0002", action="shadow", version="1"))
    with pytest.raises(UsageError, match="not served"):
        dep._verify("Z", P.DeployRequestMsg(building_id="Z", request_id="req-0003", action="shadow", version="1"))
    # a refused gate refuses the swap; a file changed inside the registry refuses everything
    bad, _ = reg.add(top_floor_onnx(tmp_path / "top.onnx"), name="top")
    with reg.lock():
        reg.record_gate(bad, "promote-x", {"verdict": "refused", "time": "now", "building": None}, "# no\n")
    with pytest.raises(UsageError, match="gate verdict is refused"):
        dep._verify("A", request("swap", str(bad)))
    blob = reg.root / reg.entry(reg.require(), bad)["blob"]
    blob.write_bytes(blob.read_bytes() + b"\0")
    with pytest.raises(UsageError, match="the file changed in the registry"):
        dep._verify("A", request("shadow", str(bad)))


def test_a_champion_that_does_not_fit_the_building_leaves_it_on_the_policy(reg):
    with reg.lock():
        reg.assign("champion", 1, None)
    ok, small = served("A"), served("S", BuildingConfig(n_floors=5, n_elevators=2))
    dep = deployment(reg, {"A": ok, "S": small})
    assert dep.live["A"].stack[-1].label == "v1" and dep.live["A"].stack[-1].role == "champion"
    assert dep.live["S"].stack[-1].label == "nearest"  # the 10x3 champion cannot serve 5x2
    assert dep.source_for(small).make(small.config)  # and what it got serves it


def test_malformed_requests_are_rejected_before_any_work():
    good = P.encode(request("swap", "1"))
    assert P.decode_deploy_request(good, "A").version == "1"
    cases = [(b"x" * 5000, "oversized"), (b"[1]", "malformed"),
             (good.replace(b'"swap"', b'"delete"'), "invalid"),
             (good.replace(b"req-0001", b"r/../x"), "invalid"),
             (good, "building_id")]
    for raw, reason in cases:
        with pytest.raises(P.Rejected) as err:
            P.decode_deploy_request(raw, "B" if reason == "building_id" else "A")
        assert err.value.reason == reason, (raw[:40], err.value.reason)


def test_a_swap_keeps_the_shield_and_rollback_goes_back_then_to_etd(reg):
    passing_evidence(reg, 1)
    b = served("A")
    dep = deployment(reg, {"A": b})
    live = dep.live["A"]
    shield = b.shield
    building = Building(CFG, "morning_rush")
    state = building.reset(1_000_700)
    msg = SimpleNamespace(seq=10, seed=1_000_700, run_id="r", episode=0)
    for _ in range(40):  # the shield accumulates memory under the first model
        building.step(b.shield.decide(state))
        state = building.state()
    before = shield.shield.commitments()
    slot, _ = dep._verify("A", request("swap", "1"))
    dep._apply(b, live, msg, ("swap", slot, request("swap", "1"), SimpleNamespace(set=lambda: None), {}))
    assert b.shield is shield and shield.dispatcher is b.policy  # the shield and its memory stay
    assert shield.shield.commitments() == before
    assert b.model_id == reg.entry(reg.require(), 1)["sha256"][:12]
    assert [s.label for s in live.stack] == ["nearest", "v1"]
    # v1 flags: back to nearest (the controller's --policy), one step later
    flag = {"monitors": ["intervention_rate"], "reasons": ["test"], "flag_seq": 10, "figures": {}}
    dep._rollback(b, live, SimpleNamespace(seq=11), flag)
    assert [s.label for s in live.stack] == ["nearest"] and live.rollbacks[-1]["steps_from_flag"] == 1
    # nearest flags too: ETD; ETD flagging leaves ETD
    dep._rollback(b, live, SimpleNamespace(seq=12), {**flag, "flag_seq": 12})
    assert [s.label for s in live.stack] == ["etd"] and live.stack[-1].role == "fallback"
    events = [e[1] for e in dep.node.events]
    assert events == ["model_swap", "rollback", "rollback"]
    rollbacks = [e[3] for e in dep.node.events if e[1] == "rollback"]
    assert [(r["from"], r["to"]) for r in rollbacks] == [("v1", "nearest"), ("nearest", "etd")]
    dep._flush_audit()
    audit = [e for e in reg.audit_log() if e.get("controller_id") == "ctl"]
    assert [e["action"] for e in audit] == ["model_swap", "rollback", "rollback"]
    assert all(e["why"] and e["time"] for e in audit) and audit[0]["evidence"].startswith("versions/1/")
    with pytest.raises(UsageError, match="already runs ETD"):
        dep._verify("A", request("rollback"))


def test_deploy_usage_errors_exit_2(capsys):
    cases = [(["swap", "1", "--building", "A", "--override", "--connect", "tcp/127.0.0.1:1"], "--override needs --reason"),
             (["swap", "1", "--building", "A,B", "--connect", "tcp/127.0.0.1:1"], "a comma list only for canary"),
             (["swap", "1", "--building", "../x", "--connect", "tcp/127.0.0.1:1"], "--building"),
             (["swap", "1", "--building", "A"], "pass --connect"),
             (["rollback", "--building", "A", "--timeout", "0", "--connect", "tcp/127.0.0.1:1"], "--timeout")]
    for argv, message in cases:
        assert main(["deploy", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, (argv, err)
    assert main(["controller", "--record-arrivals", "x"]) == 2
    assert "need --registry" in capsys.readouterr().err
