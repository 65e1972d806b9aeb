"""Deploying a policy end to end, over real processes and zenoh on loopback (docs/deployment.md,
"Walkthrough"): train a tiny model, export it, register it, promote it (the gate passes on a
budget stated below), run it in shadow, canary it on one of two buildings, hot swap it onto the
other with no step unanswered; then an adversarial ONNX is refused by the gate and by the
controller, force-swapped with an explicit override, flagged by the rollback monitors and rolled
back automatically, with no passenger waiting over 120 s. Every change is in the audit log.

The gate budget is the smoke budget cut further for the test, and says so: 4 evaluation seeds,
a 100% margin (the tiny model, a few seconds of imitation of ETD, is 5-25% behind ETD on 4
seeds with wide intervals: it is judged by the same rule, only the margin is wide), the falsifier on 4 episodes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from liftshield.cli import main
from liftshield.controller import protocol as P
from liftshield.controller.session import free_port, zenoh_config
from liftshield.deploy.registry import Registry
from liftshield.sim.config import PATTERNS, BuildingConfig
from liftshield.sim.traffic import load_arrival_log

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "default.onnx"
pytest.importorskip("torch")
pytestmark = pytest.mark.skipif(not SHIPPED.is_file(), reason="models/default.onnx not built")

TRAIN = ["train", "--preset", "best", "--episodes", "0",
         "--set", "demo_episodes=8", "--set", "pretrain_steps=1500", "--set", "hidden=32",
         "--set", "validate_every=0", "--set", "validate_episodes=1", "--set", "checkpoint_every=0",
         "--set", "replay_size=5000", "--set", "lr=0.003"]
GATE = ["--budget", "smoke", "--eval-seeds", "4", "--margin-pct", "100", "--latency-p99-ms", "100",
        "--falsify-episodes", "4", "--falsify-seconds", "30"]
STEPS, SPEED = 1500, "10"  # 200 ms a step: longer than the test (the buildings are stopped)


class Watch:
    """A zenoh observer: every command, event, shadow message of the buildings, as they come."""

    def __init__(self, endpoints: list[str]):
        # One client per building: a peer routes for its own clients only, so what building B
        # itself publishes (its fallback events, its metrics) reaches a client of B's endpoint.
        self.sessions = [self._open(e) for e in endpoints]
        self.session = self.sessions[0]
        self.lock = threading.Lock()
        self.commands: dict[str, dict[int, str]] = {}  # building -> seq -> model_id
        self.events: list[dict] = []
        self.shadow: list[dict] = []
        self.metrics: list[dict] = []
        self._seen: set = set()
        self.subs = [s.declare_subscriber(P.key("*", leaf), self._on) for s in self.sessions
                     for leaf in (P.COMMAND, P.EVENTS, P.SHADOW, P.METRICS)]
        time.sleep(0.5)

    @staticmethod
    def _open(endpoint: str):
        until = time.monotonic() + 30
        while True:  # the building listens once its process is up
            try:
                return zenoh.open(zenoh_config(None, [endpoint], None, mode="client"))
            except zenoh.ZError:
                assert time.monotonic() < until, f"{endpoint} never listened"
                time.sleep(0.2)

    def _on(self, sample) -> None:
        raw = sample.payload.to_bytes()
        msg = json.loads(raw)
        with self.lock:
            if raw in self._seen:  # the same message through both buildings' endpoints
                return
            self._seen.add(raw)
            if msg["kind"] == "command":
                self.commands.setdefault(msg["building_id"], {})[msg["seq"]] = msg["model_id"]
            elif msg["kind"] == "event":
                self.events.append(msg)
            elif msg["kind"] == "shadow":
                self.shadow.append(msg)
            elif msg["kind"] == "metrics":
                self.metrics.append(msg)

    def wait(self, what, timeout: float = 20.0):
        until = time.monotonic() + timeout
        while time.monotonic() < until:
            with self.lock:
                got = what(self)
            if got:
                return got
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting; events so far: "
                             f"{[(e['building_id'], e['event']) for e in self.events][-20:]}")

    def of(self, building: str, event: str) -> list[dict]:
        return [e for e in self.events if e["building_id"] == building and e["event"] == event]

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        for s in self.sessions:
            s.close()


@pytest.fixture
def procs(tmp_path):
    started = []

    def start(*args):
        log = open(tmp_path / f"{args[0]}-{len(started)}.log", "w")  # read on failure
        p = subprocess.Popen([sys.executable, "-m", "liftshield.cli", *args], stdout=subprocess.DEVNULL,
                             stderr=log, text=True, start_new_session=True)
        log.close()
        started.append(p)
        return p

    yield start
    for p in started:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def deploy(capsys, *argv) -> tuple[int, str]:
    code = main(["deploy", *argv])
    out = capsys.readouterr()
    return code, out.out + out.err


def test_train_register_promote_shadow_canary_swap_then_a_bad_model_is_rolled_back(tmp_path, procs, capsys):
    from test_gate import top_floor_onnx  # the adversarial ONNX: every car to the top floor

    reg_dir = tmp_path / "reg"
    reg = Registry(reg_dir)
    bad, _ = reg.add(top_floor_onnx(tmp_path / "top.onnx"), name="top-floor")
    # 1. A running site: two buildings, one controller serving from the registry. Nothing is
    #    champion yet, so both start on the controller's --policy (the shipped model).
    ends = [f"tcp/127.0.0.1:{free_port()}" for _ in range(2)]
    for bid, end in zip(("A", "B"), ends):
        procs("building", "--building-id", bid, "--listen", end, "--traffic", "quiet", "--steps", str(STEPS),
              "--speed", SPEED, "--seed", "700", "--progress-every", "10", "--quiet")
    metrics_port = free_port()
    controller = procs("controller", "--registry", str(reg_dir), "--policy", str(SHIPPED),
                       "--metrics-port", str(metrics_port),
                       "--record-arrivals", str(tmp_path / "arrivals"), "--connect", ends[0],
                       "--connect", ends[1], "--controller-id", "ctl", "--log-format", "json")
    watch = Watch(ends)
    try:
        # 2. Meanwhile: train a tiny model, export it, register it with its checkpoint.
        assert main([*TRAIN, "--out", str(tmp_path / "run")]) == 0
        assert main(["export", str(tmp_path / "run" / "checkpoint.pt"), "--out", str(tmp_path / "tiny.onnx"),
                     "--weights", "final", "--eval-episodes", "0"]) == 0
        tiny, _ = reg.add(tmp_path / "tiny.onnx", checkpoint=tmp_path / "run" / "checkpoint.pt")
        assert [d["pattern"] for d in reg.manifest(tiny)["training_distribution"]] == list(PATTERNS)
        # 3. The gate: the tiny model passes (parity with its checkpoint included); the adversary
        #    is refused by the paired evaluation. Side by side: two cores.
        bad_gate = subprocess.Popen([sys.executable, "-m", "liftshield.cli", "promote", str(bad), "--registry",
                                     str(reg_dir), *GATE, "--fail-fast"], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
        code = main(["promote", str(tiny), "--registry", str(reg_dir), *GATE])
        assert code == 0, capsys.readouterr()
        out, err = bad_gate.communicate(timeout=120)
        assert bad_gate.returncode == 1 and "paired-evaluation fail" in out, (out, err[-1500:])
        assert reg.resolve("champion") == tiny
        capsys.readouterr()
        assert controller.poll() is None, (tmp_path / "controller-2.log").read_text()[-3000:]
        ids = {v: reg.entry(reg.require(), v)["sha256"][:12] for v in (tiny, bad)}
        shipped_id = json.loads(SHIPPED.with_name("default.manifest.json").read_text())["sha256"][:12]
        assert set(watch.commands["A"].values()) == {shipped_id}  # promotion swaps nothing by itself

        # 4. Shadow: the tiny model beside the shipped one on A, compared, never applied.
        code, text = deploy(capsys, "shadow", str(tiny), "--building", "A", "--connect", ends[0])
        assert code == 0 and "accepted" in text, text
        s = watch.wait(lambda w: [s for s in w.shadow if s["building_id"] == "A" and s["steps"] >= 20])[-1]
        assert s["version"] == tiny and s["model_id"] == ids[tiny] and s["driving"] == str(SHIPPED)
        assert 0 <= s["agreement"] <= s["car_agreement"] <= 1 and s["predicted"]["predictions"] >= 2, s
        assert ids[tiny] not in watch.commands["A"].values()  # never applied

        # 5. Canary on A; B keeps the shipped model.
        code, text = deploy(capsys, "canary", str(tiny), "--buildings", "A", "--connect", ends[0])
        assert code == 0 and "accepted" in text, text
        seq_a = watch.wait(lambda w: w.of("A", "model_swap"))[-1]["seq"]
        watch.wait(lambda w: seq_a + 5 in w.commands["A"])
        assert watch.commands["A"][seq_a] == ids[tiny] and watch.commands["A"][seq_a - 1] == shipped_id
        assert ids[tiny] not in watch.commands["B"].values()

        # 6. Hot swap on B at a step boundary: every step around it answered by a command.
        code, text = deploy(capsys, "swap", str(tiny), "--building", "B", "--connect", ends[1])
        assert code == 0 and "accepted" in text, text
        seq_b = watch.wait(lambda w: w.of("B", "model_swap"))[-1]["seq"]
        watch.wait(lambda w: seq_b + 20 in w.commands["B"])
        cmds = watch.commands["B"]
        assert cmds[seq_b - 1] == shipped_id and cmds[seq_b] == ids[tiny]
        assert all(s in cmds for s in range(seq_b - 20, seq_b + 21))  # 0 missed commands
        assert not [e for e in watch.of("B", "fallback") if seq_b - 20 <= e["seq"] <= seq_b + 20]

        # 7. The adversary: refused by the controller (its gate refused it), then forced.
        code, text = deploy(capsys, "swap", str(bad), "--building", "B", "--connect", ends[1])
        assert code == 1 and "gate verdict is refused" in text, text
        code, text = deploy(capsys, "swap", str(bad), "--building", "B", "--override", "--reason",
                            "drill: the rollback", "--connect", ends[1])
        assert code == 0 and "OVERRIDE" in text, text
        forced = watch.wait(lambda w: [e for e in w.of("B", "model_swap") if e["detail"]["to"] == f"v{bad}"])[-1]
        assert forced["detail"]["override"] and forced["detail"]["reason"] == "drill: the rollback"
        back = watch.wait(lambda w: w.of("B", "rollback"), timeout=30)[-1]["detail"]
        flag = watch.of("B", "red_flag")[-1]
        assert back["from"] == f"v{bad}" and back["to"] == f"v{tiny}" and back["automatic"]
        assert back["steps_from_flag"] == 1 and back["flag_seq"] == flag["seq"], (back, flag)
        print(f"red flag {flag['detail']['monitors']} {flag['seq'] - forced['seq']} steps after the swap, "
              f"rollback {back['steps_from_flag']} step after the flag")
        watch.wait(lambda w: back["seq"] + 15 in w.commands["B"])
        assert watch.commands["B"][back["seq"]] == ids[tiny] and watch.commands["B"][back["seq"] - 1] == ids[bad]
        # 0 passengers over 120 s (those still waiting count with their wait so far)
        seen = len(watch.metrics)  # a metrics message published after the rollback's steps
        last = watch.wait(lambda w: [m for m in w.metrics[seen:] if m["building_id"] == "B"])[-1]
        assert last["figures"]["violations"] == 0 and last["figures"]["max_wait_s"] <= 120, last["figures"]

        # 8. The record: Prometheus, status, the audit log, the arrival log.
        import urllib.request

        scrape = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=5).read().decode()
        assert 'liftshield_controller_rollbacks_total{building="B"} 1.0' in scrape
        assert 'liftshield_controller_shadow_agreement{building="A"}' in scrape
        assert 'liftshield_controller_model_swaps_total{building="B",kind="swap"} 2.0' in scrape
        assert 'liftshield_controller_deploy_requests_total{outcome="refused"} 1.0' in scrape
        status = json.loads(next(r.ok.payload.to_bytes() for r in watch.session.get(
            P.key("B", P.STATUS), timeout=3) if r.ok))
        assert status["deployment"]["driving"]["label"] == f"v{tiny}"
        assert status["deployment"]["rollbacks"][-1]["steps_from_flag"] == 1
    finally:
        watch.close()
    audit = [e for e in reg.audit_log() if e.get("controller_id") == "ctl"]
    actions = [(e["action"], e.get("building")) for e in audit]
    assert ("shadow_started", "A") in actions and ("model_swap", "A") in actions
    assert ("deploy_refused", "B") in actions and ("rollback", "B") in actions
    swaps = [e for e in audit if e["action"] == "model_swap" and e["building"] == "B"]
    assert [e["model"] for e in swaps] == [f"v{tiny}", f"v{bad}"] and swaps[1]["override"]
    assert all(e["time"] and e["why"] for e in audit), audit
    assert swaps[0]["evidence"].startswith(f"versions/{tiny}/evidence/")
    logs = sorted((tmp_path / "arrivals" / "A").glob("*.csv"))
    assert logs, "no arrival log"
    rows = load_arrival_log(logs[0], BuildingConfig(episode_steps=STEPS))
    assert sum(len(v) for v in rows.values()) > 20
