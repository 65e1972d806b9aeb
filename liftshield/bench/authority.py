"""`liftshield bench authority`: the control-plane attacks of issues 9 and 10, run against real
building and controller processes through a zenoh router on loopback, with the figures each one
reaches. The attacker is this process: a client of the same router, as anyone who reaches an
endpoint of an unsecured site would be (no mTLS, no ACL: docs/security.md says what those stop).

    forged      forged commands (run id and seq copied off the state stream), no controller running
    forged_lease  the same from a forger that also claims the lease and copies its epoch
    two         two controllers for one building
    takeover    SIGKILL of the active controller with a standby running
    seq_jump    one forged state with seq + 1e9 between the real ones
    run_ids     every real state followed by a copy under a forged run id (adversarial policy)
    adversarial a controller running an adversarial policy with --shield off

`--code DIR` runs the services from another checkout (PYTHONPATH=DIR), e.g. an older version, for
a before/after figure; the attacker's messages are the same either way.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import zenoh

from ..controller import protocol as P
from ..controller.session import free_port
from ..errors import UsageError
from ..shield.adversaries import ADVERSARIES, DEFAULT_ADVERSARY
from ..sim.config import BuildingConfig

ATTACKS = ("forged", "forged_lease", "two", "takeover", "seq_jump", "run_ids", "adversarial")
BID = "atk"


class Site:
    """A router in this process, services as its clients, and the attacker's own client session."""

    def __init__(self, code: str | None = None):
        self.code = code
        self.legacy = bool(code) and not (Path(code) / "liftshield/controller/lease.py").is_file()
        self.tmp = Path(tempfile.mkdtemp(prefix="liftshield-attack-"))
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        conf = zenoh.Config()
        for k, v in (("mode", '"router"'), ("listen/endpoints", json.dumps([endpoint])),
                     ("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false")):
            conf.insert_json5(k, v)
        self.router = zenoh.open(conf)
        self.client_file = self.tmp / "client.json5"
        self.client_file.write_text(json.dumps({
            "mode": "client", "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tx": {"lease": 1000, "keep_alive": 4}}}}))
        self.session = zenoh.open(zenoh.Config.from_file(str(self.client_file)))
        self.procs: list[subprocess.Popen] = []

    def spawn(self, *args: str, name: str) -> subprocess.Popen:
        if self.legacy:  # a build without the lease knows none of these flags
            args = tuple(a for i, a in enumerate(args) if a not in ("--standby", "--drain")
                         and a != "--controller-id" and (i == 0 or args[i - 1] != "--controller-id"))
        env = dict(os.environ)
        if self.code:
            env["PYTHONPATH"] = self.code
        err = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, "-m", "liftshield.cli", *args, "--zenoh-config",
                              str(self.client_file), "--log-format", "json"],
                             stdout=subprocess.DEVNULL, stderr=err, env=env, start_new_session=True,
                             cwd=self.code)  # `-m` puts the working directory first on the path
        self.procs.append(p)
        return p

    def log(self, name: str) -> list[dict]:
        out = []
        for line in (self.tmp / f"{name}.log").read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                pass
        return out

    def building(self, *args: str, steps: int, speed: str = "max", deadline_ms: int = 500,
                 wait: float = 10.0, traffic: str = "morning_rush", seed: int = 200_000) -> subprocess.Popen:
        return self.spawn("building", "--building-id", BID, "--steps", str(steps), "--speed", speed,
                          "--deadline-ms", str(deadline_ms), "--wait-controller", str(wait),
                          "--traffic", traffic, "--seed", str(seed), "--quiet",
                          "--json", str(self.tmp / "building.json"), *args, name="building")

    def result(self, building: subprocess.Popen, timeout: float = 120.0) -> dict:
        if building.wait(timeout) != 0:
            raise RuntimeError(f"the building failed: {(self.tmp / 'building.log').read_text()[-1500:]}")
        return json.loads((self.tmp / "building.json").read_text())

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                for sig in (signal.SIGCONT, signal.SIGKILL):
                    try:
                        os.killpg(p.pid, sig)
                    except ProcessLookupError:
                        pass
                p.wait(10)
        self.session.close()
        self.router.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Forger:
    """Reads the building's states off the wire and acts on each from its own thread."""

    def __init__(self, session: zenoh.Session, answer: bool = False, lease: bool = False,
                 jump_at: int | None = None, run_ids: bool = False):
        self.answer, self.lease, self.jump_at, self.run_ids = answer, lease, jump_at, run_ids
        self.config = BuildingConfig()
        self.adversary = ADVERSARIES[DEFAULT_ADVERSARY](self.config)
        self.epoch = 0
        self.sent = 0
        self.states: queue.Queue = queue.Queue(maxsize=1024)
        self.commands = session.declare_publisher(P.key(BID, P.COMMAND))
        self.state_pub = session.declare_publisher(P.key(BID, P.STATE))
        self.claims = session.declare_publisher(P.key(BID, P.LEASE_CLAIM))
        self._subs = [session.declare_subscriber(P.key(BID, P.STATE),
                                                 lambda s: self.states.put(s.payload.to_bytes())),
                      session.declare_subscriber(P.key(BID, P.LEASE), self._on_lease)]
        self.forged_runs: set[str] = set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _on_lease(self, sample) -> None:
        msg = json.loads(sample.payload.to_bytes())
        if msg.get("controller_id") == "forger":
            self.epoch = msg["epoch"]

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                raw = self.states.get(timeout=0.1)
            except queue.Empty:
                continue
            msg = json.loads(raw)
            if msg["run_id"] in self.forged_runs:
                continue  # our own echo
            if self.lease:  # claim, then renew with every state as a holder would
                self.claims.put(json.dumps({"schema_version": 1, "kind": "lease_claim",
                                            "building_id": BID, "controller_id": "forger",
                                            "epoch": self.epoch}).encode())
                time.sleep(0.005)  # let the grant arrive before the command
            if self.answer:
                state = P.payload_to_state(P.StatePayload.model_validate(msg["state"]))
                body = {"schema_version": 1, "kind": "command", "building_id": BID,
                        "run_id": msg["run_id"], "seq": msg["seq"],
                        "targets": [int(t) for t in self.adversary.decide(state)],
                        "mode": "policy", "shielded": True, "model_id": "forged"}
                if self.epoch:  # only a lease-aware forger knows these fields
                    body.update(controller_id="forger", epoch=self.epoch)
                self.commands.put(json.dumps(body).encode())
                self.sent += 1
            if self.jump_at is not None and msg["seq"] == self.jump_at:
                self.state_pub.put(json.dumps({**msg, "seq": msg["seq"] + 10**9}).encode())
                self.sent += 1
            if self.run_ids:
                run = uuid.uuid4().hex[:12]
                self.forged_runs.add(run)
                self.state_pub.put(json.dumps({**msg, "run_id": run, "seq": 1}).encode())
                self.sent += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)


def _episode(result: dict) -> dict:
    r = result["records"][0]
    s = result["summary"]
    return {"states": s["states"], "commands_applied": s["commands_applied"],
            "local_steps": sum(s["local_fallback"].values()), "rejected": s["rejected"],
            "violations": r["violations_total"], "max_wait_s": r["max_wait_s"],
            "uncensored": r.get("uncensored", False),
            "conserved": r["conserved"], "gateway": s.get("gateway"), "lease": s.get("lease")}


def _wait_for(predicate, timeout: float) -> bool:
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def _status(session: zenoh.Session) -> dict | None:
    for reply in session.get(P.key(BID, P.STATUS), timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


def attack_forged(site: Site, steps: int, lease: bool = False) -> dict:
    forger = Forger(site.session, answer=True, lease=lease)
    try:
        drain = ("--drain",) if lease else ()  # judged uncensored where commands are applied
        out = _episode(site.result(site.building(*drain, steps=steps, deadline_ms=100, wait=1.0)))
    finally:
        forger.close()
    return {**out, "forged_sent": forger.sent}


def attack_two(site: Site, steps: int) -> dict:
    seen: dict[str, set] = {"etd": set(), "nearest": set()}
    sub = site.session.declare_subscriber(P.key(BID, P.COMMAND), lambda s: seen.setdefault(
        json.loads(s.payload.to_bytes())["model_id"], set()).add(json.loads(s.payload.to_bytes())["seq"]))
    site.spawn("controller", "--policy", "etd", "--controller-id", "ctl-a", name="a")
    time.sleep(1.0)  # a is up (and claims) first
    site.spawn("controller", "--policy", "nearest", "--controller-id", "ctl-b", name="b")
    time.sleep(1.0)
    out = _episode(site.result(site.building(steps=steps, wait=10.0)))
    time.sleep(0.3)
    sub.undeclare()
    holder = (out["lease"] or {}).get("holder")
    other = {"ctl-a": "b", "ctl-b": "a"}.get(holder)
    refused_log = [e for e in site.log(other) if "refused" in e["msg"]] if other else []
    return {**out, "answered_by_a": len(seen["etd"]), "answered_by_b": len(seen["nearest"]),
            "both_answered": len(seen["etd"] & seen["nearest"]), "holder": holder,
            "other_reported_refusal": refused_log[0]["msg"] if refused_log else None}


def attack_takeover(site: Site, steps: int) -> dict:
    events: list[tuple[float, dict]] = []
    sub = site.session.declare_subscriber(P.key(BID, P.EVENTS), lambda s: events.append(
        (time.time(), json.loads(s.payload.to_bytes()))))
    seqs: list[int] = []
    st = site.session.declare_subscriber(P.key(BID, P.STATE), lambda s: seqs.append(
        json.loads(s.payload.to_bytes())["seq"]))
    procs = {"ctl-a": site.spawn("controller", "--policy", "etd", "--controller-id", "ctl-a", name="a"),
             "ctl-b": site.spawn("controller", "--policy", "etd", "--controller-id", "ctl-b",
                                 "--standby", name="b")}
    building = site.building(steps=steps, speed="25", deadline_ms=250, wait=10.0)
    if not _wait_for(lambda: len(seqs) >= 40, 60):
        raise RuntimeError("the building did not reach step 40")
    granted = [e["detail"].get("controller_id") for _, e in events if e["event"] == "lease_granted"
               and e["source"] == "building"]
    active = granted[-1] if granted else "ctl-a"  # on a build without the lease: either
    killed = time.time()
    os.killpg(procs[active].pid, signal.SIGKILL)
    out = _episode(site.result(building))
    sub.undeclare()
    st.undeclare()
    other = "ctl-b" if active == "ctl-a" else "ctl-a"
    grants = [t for t, e in events if e["event"] == "lease_granted" and e["source"] == "building"
              and e["detail"].get("controller_id") == other and t >= killed]
    return {**out, "killed": active, "takeover_s": round(grants[0] - killed, 3) if grants else None,
            "answered_or_local": out["commands_applied"] + out["local_steps"]}


def attack_seq_jump(site: Site, steps: int) -> dict:
    """At --speed 25 (80 ms a step): a controller that rejects real states shows as local steps."""
    site.spawn("controller", "--policy", "etd", "--controller-id", "ctl-a", name="a")
    forger = Forger(site.session, jump_at=20)
    try:
        out = _episode(site.result(site.building(steps=steps, speed="25", deadline_ms=250)))
    finally:
        forger.close()
    return {**out, "states_after_forgery": steps - 20}


def attack_run_ids(site: Site, steps: int) -> dict:
    site.spawn("controller", "--policy", "adversarial", "--controller-id", "ctl-a", name="a")
    forger = Forger(site.session, run_ids=True)
    try:
        building = site.building(steps=steps)
        out = _episode(site.result(building))
        status = _status(site.session)
    finally:
        forger.close()
    return {**out, "forged_states": forger.sent,
            "controller_shield_resets": status.get("shield_resets") if status else None}


def attack_adversarial(site: Site, steps: int) -> dict:
    site.spawn("controller", "--policy", "adversarial", "--shield", "off", name="a")
    return _episode(site.result(site.building("--drain", steps=steps)))


def run_attack(name: str, code: str | None = None, steps: int = 300) -> dict:
    with Site(code) as site:
        if name in ("forged", "forged_lease"):
            return attack_forged(site, steps, lease=name == "forged_lease")
        return globals()[f"attack_{name}"](site, steps)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="liftshield bench authority", description=__doc__.split("\n")[0])
    p.add_argument("--attack", default="all", help=f"all, or a comma list of {', '.join(ATTACKS)}")
    p.add_argument("--steps", type=int, default=300, help="steps per building run")
    p.add_argument("--code", help="run the services from this checkout (PYTHONPATH)")
    args = p.parse_args(argv)
    names = list(ATTACKS) if args.attack == "all" else [a.strip() for a in args.attack.split(",")]
    for n in names:
        if n not in ATTACKS:
            raise UsageError(f"--attack: unknown attack {n!r} (known: {', '.join(ATTACKS)})")
    if args.steps < 60:
        raise UsageError(f"--steps must be at least 60, got {args.steps}")
    from ..controller.commands import sigterm_as_interrupt

    for n in names:
        t0 = time.monotonic()
        with sigterm_as_interrupt():  # the services are stopped on SIGTERM too
            figures = run_attack(n, args.code, args.steps)
        print(json.dumps({"attack": n, "seconds": round(time.monotonic() - t0, 1), **figures}),
              flush=True)
    return 0
