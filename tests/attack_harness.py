"""Shared pieces of the attack tests (tests/test_attacks_*.py): a real `liftshield controller`
process on loopback, real buildings (BuildingNode) in this process, and an attacker in its own
process (`python -m tests.attack_harness flood ...`) so its flood does not share our GIL.

Each test prints one `ATTACK name: figure ...` line (run with -s to see them); with
LIFTSHIELD_ATTACK_LOG=FILE they are also appended to FILE as JSON lines. Flags the controller under
test does not know are left out, so the same tests measure an older build's figures (before/after).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "default.onnx"


def report(name: str, **figures) -> None:
    line = " ".join(f"{k}={v}" for k, v in figures.items())
    print(f"ATTACK {name}: {line}", flush=True)
    if os.environ.get("LIFTSHIELD_ATTACK_LOG"):
        with open(os.environ["LIFTSHIELD_ATTACK_LOG"], "a") as f:
            f.write(json.dumps({"attack": name, **figures}) + "\n")


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "liftshield.cli", *args]


@lru_cache(maxsize=None)
def _controller_help() -> str:
    return subprocess.run(cli("controller", "--help"), capture_output=True, text=True,
                          timeout=60).stdout


def known(args: tuple[str, ...]) -> list[str]:
    """`args` without the flags (and their values) this build's controller does not have."""
    out, skip = [], False
    for i, a in enumerate(args):
        if skip:
            skip = False
            continue
        if a.startswith("--") and a not in _controller_help():
            skip = i + 1 < len(args) and not args[i + 1].startswith("--")
            continue
        out.append(a)
    return out


def kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(10)


@contextmanager
def controller(endpoint: str, *args: str):
    """A controller process listening on `endpoint` (killed afterwards, whatever happens); its
    stderr goes to a file (`proc.log`), so a chatty build cannot block on a full pipe."""
    import tempfile

    log = tempfile.NamedTemporaryFile("w+", prefix="liftshield-controller-", suffix=".log")
    proc = subprocess.Popen(cli("controller", "--listen", endpoint, "--log-level", "error",
                                *known(args)),
                            start_new_session=True, stderr=log, text=True)
    proc.log = Path(log.name)
    try:
        _wait_listening(proc, endpoint)
        yield proc
    finally:
        kill(proc)
        log.close()


def _wait_listening(proc: subprocess.Popen, endpoint: str, timeout: float = 20.0) -> None:
    """Until the controller accepts connections on its port (and is still ours: alive)."""
    import socket

    host, port = endpoint.split("/")[1].rsplit(":", 1)
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if proc.poll() is not None:
            raise RuntimeError(f"controller exited {proc.returncode}: "
                               f"{proc.log.read_text()[-500:]}")
        try:
            socket.create_connection((host, int(port)), 0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError("controller did not listen in time")


def metric(port: int, name: str) -> float:
    """The sum of a Prometheus metric's samples (every label set) on a controller's /metrics."""
    import urllib.request

    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    return sum(float(line.rsplit(" ", 1)[1]) for line in text.splitlines()
               if line.startswith(name + "{") or line.startswith(name + " "))


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@contextmanager
def session(endpoint: str):
    from liftshield.controller.session import open_session, zenoh_config

    with open_session(zenoh_config(connect=[endpoint])) as s:
        yield s


def status(s, building: str = "*", timeout: float = 3.0) -> dict[str, dict]:
    from liftshield.controller import protocol as P

    out = {}
    for reply in s.get(P.key(building, P.STATUS), timeout=timeout):
        if reply.ok is not None:
            d = json.loads(reply.ok.payload.to_bytes())
            out[d["building_id"]] = d
    return out


def run_building(endpoint: str, building_id: str, steps: int, seed: int = 1_000_000,
                 deadline_s: float = 0.25, config=None, traffic: str = "morning_rush",
                 speed: float | None = None) -> dict:
    """One real building, lockstep by default, for `steps` steps; its summary (and applied count)."""
    from liftshield.controller.building_node import BuildingNode, BuildingOptions
    from liftshield.controller.telemetry import make_logger
    from liftshield.sim.config import BuildingConfig

    with session(endpoint) as s:
        opts = BuildingOptions(building_id=building_id, traffic=[traffic], seeds=[seed],
                               steps=steps, speed=speed, deadline_s=deadline_s,
                               wait_controller_s=30.0, progress_every=10 ** 6)
        node = BuildingNode(s, config or BuildingConfig(), opts,
                            logger=make_logger(f"attack.{building_id}", "text", "error"))
        node.run()
        return node.summary()


class BuildingThread(threading.Thread):
    def __init__(self, *args, **kwargs):
        super().__init__(daemon=True)
        self.args, self.kwargs, self.summary, self.error = args, kwargs, None, None

    def run(self):
        try:
            self.summary = run_building(*self.args, **self.kwargs)
        except Exception as err:  # surfaced by the test
            self.error = err


def missed(summary: dict) -> int:
    return sum(summary["local_fallback"].values())


WAITING_BOUND = 250  # sim.limits.MAX_WAITING_PER_FLOOR (a literal: older builds lack the module)


def crowded(n_floors: int, waiting: int) -> dict:
    """State fields of a building whose every floor has `waiting` passengers, both calls lit and
    100 s old: the shield's forward model then rebuilds every one of them."""
    return dict(waiting=[waiting] * n_floors, hall_up=[True] * (n_floors - 1) + [False],
                hall_down=[False] + [True] * (n_floors - 1), wait_up=[100.0] * n_floors,
                wait_down=[100.0] * n_floors)


def grant(s, building_id: str, run_id: str, seq: int, epoch: int) -> None:
    """Play a building's side of the lease (where the build has one): name `run_id` and grant the
    lease to the controller serving `building_id` (read from its status)."""
    from liftshield.controller import protocol as P

    if not hasattr(P, "LeaseMsg"):
        return
    holder = status(s, building_id).get(building_id, {}).get("controller_id", "")
    s.put(P.key(building_id, P.LEASE), P.encode(P.LeaseMsg(
        building_id=building_id, run_id=run_id, seq=seq, controller_id=holder, epoch=epoch,
        expires_s=1.0)))


def state_payload(building_id: str, seq: int = 1, run_id: str = "forged", config=None,
                  steps: int = 20, **state_changes) -> bytes:
    """A valid state message (a real building's snapshot), with any field overridden."""
    from liftshield.controller import protocol as P
    from liftshield.sim.building import Building
    from liftshield.sim.config import BuildingConfig

    config = config or BuildingConfig()
    b = Building(config, "morning_rush")
    b.reset(1)
    for _ in range(steps):
        b.step([4, 0, 8][: config.n_elevators] + [0] * max(0, config.n_elevators - 3))
    state = {**P.state_to_payload(b.state()), **state_changes}
    return json.dumps({"schema_version": 1, "kind": "state", "building_id": building_id,
                       "run_id": run_id, "seq": seq, "episode": 0, "seed": 1, "deadline_ms": 500.0,
                       "config": config.model_dump(mode="json"), "state": state}).encode()


@contextmanager
def attacker(endpoint: str, mode: str, key: str, seconds: float, *extra: str):
    """`flood` in its own process: publishes on `key` until `seconds` have passed."""
    proc = subprocess.Popen([sys.executable, "-m", "tests.attack_harness", mode, endpoint, key,
                             str(seconds), *extra], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready", "the attacker did not start"
        yield proc
    finally:
        kill(proc)


def _flood(endpoint: str, key: str, seconds: float, kind: str) -> None:
    """Garbage at full rate: half not JSON, half a schema-valid state of the wrong shape (two
    cars in a three-car building) with a sequence number far ahead: the kind that passes a JSON
    check and would supersede the real state."""
    bid = key.split("/")[1]
    cars = json.loads(state_payload(bid))["state"]["cars"]
    shaped = state_payload(bid, seq=10 ** 9, run_id="r", cars=cars[:2])
    with session(endpoint) as s:
        pub = s.declare_publisher(key)
        time.sleep(0.3)
        print("ready", flush=True)
        sent, until = 0, time.monotonic() + seconds
        base = json.loads(state_payload(bid))
        while time.monotonic() < until:
            if kind == "heavy":  # valid, in sequence, every count at its bound: slow decisions
                if sent % 100 == 0:  # as its building would: name the run, grant the lease
                    grant(s, bid, base["run_id"], sent + 1, 1)
                step = 20 + sent
                nf = len(base["state"]["waiting"])
                base["seq"], base["state"]["step"], base["state"]["time_s"] = sent + 1, step, step * 2.0
                base["state"].update(crowded(nf, WAITING_BOUND))
                pub.put(json.dumps(base).encode())
                sent += 1
                time.sleep(0.002)
                continue
            if kind == "big":
                pub.put(b"x" * (8 * 1024 * 1024))
                sent += 1
                time.sleep(0.01)
                continue
            pub.put(b"{garbage" if sent % 2 else shaped)
            sent += 1


if __name__ == "__main__":
    mode, endpoint, key, seconds, *rest = sys.argv[1:]
    if mode == "flood":
        _flood(endpoint, key, float(seconds), rest[0] if rest else "garbage")
