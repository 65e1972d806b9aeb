"""A whole secured site on loopback, every part its own OS process as deployed (docs/security.md):
`liftshield certs make`, `liftshield site-config`, `liftshield router`, then the building and the
controller on their mTLS client configs. The demo's equivalence check holds through the router
and its access control: the zenoh run's metrics equal the in-process run's, 0 missed commands."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from liftshield import cli
from liftshield.evaluation import RECORD_META
from liftshield.controller.policy_source import default_model
from liftshield.controller.session import free_port

POLICY = str(default_model()) if default_model() else "etd"


@pytest.fixture
def spawn():
    procs = []

    def start(*args):
        p = subprocess.Popen([sys.executable, "-m", "liftshield.cli", *args],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)


def test_a_secured_site_runs_the_demo_equivalence_check(spawn, tmp_path):
    port = free_port()
    certs, conf = tmp_path / "certs", tmp_path / "conf"
    assert cli.main(["certs", "make", "--out", str(certs), "--site", "loop",
                     "--buildings", "eq", "--controllers", "ctl"]) == 0
    assert cli.main(["site-config", "--certs", str(certs), "--out", str(conf),
                     "--router", f"tls/127.0.0.1:{port}"]) == 0
    assert not (conf / "ca.key").exists() and all(
        "BEGIN" not in p.read_text() for p in conf.iterdir())  # configs name key files only
    router = spawn("router", "--zenoh-config", str(conf / "router.r1.json5"), "--log-format", "json")
    until = time.monotonic() + 20
    while True:
        assert router.poll() is None, router.stderr.read()[-2000:]
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            break
        except OSError:
            assert time.monotonic() < until
            time.sleep(0.05)
    out = tmp_path / "b.json"
    controller = spawn("controller", "--policy", POLICY, "--log-format", "json",
                       "--zenoh-config", str(conf / "controller.ctl.json5"))
    building = spawn("building", "--building-id", "eq", "--speed", "max", "--traffic", "quiet",
                     "--episodes", "2", "--seed", "11", "--deadline-ms", "5000", "--quiet",
                     "--log-format", "json", "--json", str(out),
                     "--zenoh-config", str(conf / "building.eq.json5"))
    evaluation = spawn("eval", "--policy", POLICY, "--shield", "on", "--traffic", "quiet",
                       "--episodes", "2", "--seed", "11", "--censored", "--json", str(tmp_path / "eval.json"))
    assert building.wait(120) == 0, building.stderr.read()[-2000:]
    assert evaluation.wait(120) == 0, evaluation.stderr.read()[-2000:]
    status = spawn("status", "--zenoh-config", str(conf / "observer.ops.json5"), "--timeout", "1")
    assert status.wait(30) == 0, status.stderr.read()
    line = json.loads(status.stdout.read().splitlines()[0])
    assert line["building_id"] == "eq" and line["commands"] == 2 * 300
    assert controller.poll() is None
    result = json.loads(out.read_text())
    summary = result["summary"]
    assert summary["local_fallback"] == {} and summary["rejected"] == {}
    assert summary["commands_applied"] == summary["states"] == 2 * 300  # 0 missed commands
    expected = json.loads((tmp_path / "eval.json").read_text())
    assert len(expected) == len(result["records"]) == 1
    for got, want in zip(result["records"], expected):
        assert got["conserved"]
        for k, v in want.items():
            if k not in ("policy", *RECORD_META):
                assert got[k] == v, (k, got[k], v)
    os.killpg(controller.pid, signal.SIGTERM)
    controller.wait(10)
    for proc in (building, controller):  # the trusted-host warning is for plain links only
        msgs = [json.loads(x)["msg"] for x in proc.stderr.read().splitlines() if x.startswith("{")]
        assert msgs and not any("trusted-host" in m for m in msgs), msgs


def _listening(port: int, proc) -> None:
    until = time.monotonic() + 20
    while True:
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            assert time.monotonic() < until
            time.sleep(0.05)


def test_two_routers_route_between_them_and_both_enforce(spawn, tmp_path):
    """Redundant routers: r2 dials r1 over mTLS (its certificate must name the address), the
    controller is on r1 and the buildings on r2; commands cross, forgeries stop at r2."""
    import zenoh

    from liftshield.controller import protocol as P

    p1, p2 = free_port(), free_port()
    certs, conf = tmp_path / "certs", tmp_path / "conf"
    assert cli.main(["certs", "make", "--out", str(certs), "--site", "two", "--routers", "r1,r2",
                     "--buildings", "A,B"]) == 0
    assert cli.main(["site-config", "--certs", str(certs), "--out", str(conf),
                     "--router", f"tls/127.0.0.1:{p1}", "--router", f"tls/127.0.0.1:{p2}"]) == 0
    r1 = spawn("router", "--zenoh-config", str(conf / "router.r1.json5"))
    _listening(p1, r1)
    r2 = spawn("router", "--zenoh-config", str(conf / "router.r2.json5"))
    _listening(p2, r2)

    def client(name, port):
        c = json.loads((conf / f"{name}.json5").read_text().split("\n", 1)[1])
        c["connect"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
        return zenoh.open(zenoh.Config.from_json5(json.dumps(c)))

    ctl, a, b = client("controller.ctl", p1), client("building.A", p2), client("building.B", p2)
    try:
        got = []
        a.declare_subscriber(P.key("A", P.COMMAND), lambda s: got.append(s.payload.to_bytes()))
        until = time.monotonic() + 10  # r2's link to r1 and the declarations settle
        while not got and time.monotonic() < until:
            ctl.put(P.key("A", P.COMMAND), b"real")
            time.sleep(0.1)
        assert got and set(got) == {b"real"}
        got.clear()
        for _ in range(10):
            b.put(P.key("A", P.COMMAND), b"forged")
        ctl.put(P.key("A", P.COMMAND), b"real")
        time.sleep(0.5)
        assert got == [b"real"]
    finally:
        for s in (ctl, a, b):
            s.close()
