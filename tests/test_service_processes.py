"""The two services as real OS processes over zenoh on loopback: lockstep equivalence with
in-process evaluation, and the controller killed or hung mid-episode."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from liftshield.controller.policy_source import default_model
from liftshield.controller.session import free_port
from liftshield.evaluation import RECORD_META

# The shipped policy when it is there; ETD under the shield until then.
POLICY = str(default_model()) if default_model() else "etd"


@pytest.fixture
def spawn():
    procs = []

    def start(*args, out=subprocess.DEVNULL):
        p = subprocess.Popen([sys.executable, "-m", "liftshield.cli", *args], stdout=out,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(p)
        return p

    yield start
    for p in procs:  # every process group we started, also on failure
        if p.poll() is None:
            for sig in (signal.SIGCONT, signal.SIGKILL):
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            p.wait(10)


def test_lockstep_over_zenoh_equals_in_process_eval(spawn, tmp_path):
    port, out = free_port(), tmp_path / "b.json"
    endpoint = f"tcp/127.0.0.1:{port}"
    building = spawn("building", "--building-id", "eq", "--listen", endpoint, "--speed", "max",
                     "--traffic", "morning_rush,quiet", "--episodes", "2", "--seed", "11",
                     "--deadline-ms", "5000", "--quiet", "--json", str(out))
    controller = spawn("controller", "--policy", POLICY, "--connect", endpoint)
    # `liftshield eval` in-process on the same seeds, started alongside (same code on disk)
    evaluation = spawn("eval", "--policy", POLICY, "--shield", "on", "--traffic", "morning_rush,quiet",
                       "--episodes", "2", "--seed", "11", "--censored", "--json", str(tmp_path / "eval.json"))
    assert building.wait(120) == 0, building.stderr.read()[-2000:]
    assert evaluation.wait(120) == 0, evaluation.stderr.read()[-2000:]
    assert controller.poll() is None  # still serving
    result = json.loads(out.read_text())
    assert result["summary"]["local_fallback"] == {} and result["summary"]["rejected"] == {}
    expected = json.loads((tmp_path / "eval.json").read_text())
    assert len(expected) == len(result["records"]) == 2
    for got, want in zip(result["records"], expected):
        assert got["traffic"] == want["traffic"] and got["conserved"]
        for k, v in want.items():
            if k not in ("policy", *RECORD_META):
                assert got[k] == v, (want["traffic"], k, got[k], v)


def _follow(proc, lines: list):
    for line in proc.stdout:
        lines.append(line)


def _step(lines: list) -> int:
    steps = [int(m.group(1)) for line in lines if (m := re.search(r"step\s+(\d+)/", line))]
    return steps[-1] if steps else 0


def _wait_step(lines, step: int, timeout: float = 60.0):
    until = time.monotonic() + timeout
    while _step(lines) < step:
        assert time.monotonic() < until, f"building stuck at step {_step(lines)}"
        time.sleep(0.02)


@pytest.mark.parametrize("fault", ["kill", "stop"])
def test_controller_fault_mid_episode(spawn, tmp_path, fault):
    """Killed (SIGKILL) or hung (SIGSTOP): the building serves itself within a step or the lease,
    every passenger is accounted for, and control returns to a restarted / resumed controller."""
    port, out = free_port(), tmp_path / "b.json"
    endpoint = f"tcp/127.0.0.1:{port}"
    deadline_ms = 250  # above the 80 ms step of --speed 25: a busy machine must not look faulty
    building = spawn("building", "--building-id", "f1", "--listen", endpoint, "--speed", "25",
                     "--deadline-ms", str(deadline_ms),
                     "--steps", "150", "--traffic", "lunch_time", "--progress-every", "5",
                     "--no-table", "--json", str(out), "--log-format", "json", out=subprocess.PIPE)
    lines: list[str] = []
    reader = threading.Thread(target=_follow, args=(building, lines), daemon=True)
    reader.start()
    controller = spawn("controller", "--policy", POLICY, "--connect", endpoint)
    _wait_step(lines, 30)
    signalled = time.time()
    os.killpg(controller.pid, signal.SIGKILL if fault == "kill" else signal.SIGSTOP)
    faulted_at = _step(lines)
    _wait_step(lines, faulted_at + 30)  # 2.4 s: past the 1 s lease
    if fault == "kill":
        controller.wait(10)
        spawn("controller", "--policy", POLICY, "--connect", endpoint)
    else:
        os.killpg(controller.pid, signal.SIGCONT)
    assert building.wait(60) == 0, building.stderr.read()[-2000:]
    logs = [json.loads(line) for line in building.stderr.read().splitlines() if line.startswith("{")]
    lost = [e["ts"] for e in logs if e["msg"] == "controller token lost"]
    assert lost, [e["msg"] for e in logs]
    noticed = lost[0] - signalled
    # killed: the link closes at once; hung: the 1 s lease runs out ("within about a second")
    assert noticed < (0.5 if fault == "kill" else 2.0), noticed
    print(f"{fault}: token loss noticed {noticed * 1000:.0f} ms after the signal")
    summary = json.loads(out.read_text())["summary"]
    record = json.loads(out.read_text())["records"][0]
    local = summary["local_fallback"]
    assert record["conserved"], "a passenger went missing"
    assert local.get("no_controller", 0) > 0, local  # the token's loss was noticed
    # Noticed within a step (a killed peer's link closes) or the lease (a hung one stops
    # answering keep-alives): steps lost to waiting out deadlines stay within that bound.
    bound = 2 if fault == "kill" else int(1.6 * 1000 / deadline_ms) + 2
    assert local.get("timeout", 0) <= bound, local
    assert summary["control_returns"] >= 1
    assert summary["commands_applied"] - faulted_at >= 10  # the controller is back in charge
    assert summary["commands_applied"] + sum(local.values()) == 150
