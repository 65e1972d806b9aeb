"""What an operator touches: the zenoh configs of liftshield/deploy (peer and a router-based site),
the refusal of a bad model (exit 2, one line), Prometheus metrics and JSON logs."""

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from liftshield import cli
from liftshield.controller.building_node import BuildingNode, BuildingOptions
from liftshield.controller.controller_node import ControllerNode
from liftshield.controller.policy_source import PolicySource, default_model
from liftshield.controller.session import free_port, open_session, zenoh_config
from liftshield.sim.config import BuildingConfig

DEPLOY = Path(__file__).resolve().parents[1] / "liftshield" / "deploy"
MODEL = default_model()


def test_every_shipped_zenoh_config_loads():
    files = sorted((DEPLOY / "zenoh").glob("*.json5"))
    assert len(files) >= 4
    for f in files:  # endpoints replaced so nothing binds a fixed port
        zenoh_config(listen=[f"tcp/127.0.0.1:{free_port()}"], connect=[], config_file=str(f))


def test_a_router_based_site_serves_a_building():
    port = free_port()
    router_conf = zenoh_config(listen=[f"tcp/127.0.0.1:{port}"],
                               config_file=str(DEPLOY / "zenoh" / "router.json5"))
    client = str(DEPLOY / "zenoh" / "site-client.json5")
    with open_session(router_conf), \
            open_session(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"], config_file=client)) as c, \
            open_session(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"], config_file=client)) as b:
        node = ControllerNode(c, PolicySource("scan"), None)
        worker = node.start()
        try:
            building = BuildingNode(b, BuildingConfig(), BuildingOptions(
                building_id="site-7", steps=60, speed=None, deadline_s=5.0, wait_controller_s=10.0))
            records = building.run()
        finally:
            node.stop()
            worker.join(5)
    assert building.applied == 60 and not building.fallback and records[0]["conserved"]


def _corrupt(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07 this is not a protobuf")
    return str(bad)


def _tampered(tmp_path):
    if MODEL is None:
        pytest.skip("no models/default.onnx yet")
    m = tmp_path / "m.onnx"
    m.write_bytes(MODEL.read_bytes() + b"\x00")
    (tmp_path / "m.manifest.json").write_text(MODEL.with_name("default.manifest.json").read_text())
    return str(m)


@pytest.mark.parametrize("args, words", [
    (lambda t: ["--policy", str(t / "missing.onnx")], "no ONNX file"),
    (lambda t: ["--policy", _corrupt(t), "--allow-unverified"], "not a loadable ONNX model"),
    (lambda t: ["--policy", _corrupt(t)], "no manifest"),
    (lambda t: ["--policy", _tampered(t)], "does not match its manifest"),
    (lambda t: ["--policy", "nope"], "unknown policy"),
    (lambda t: ["--buildings", "a/b"], "--buildings"),
])
def test_controller_refuses_to_start_with_one_line(tmp_path, capsys, args, words):
    code = cli.main(["controller", *args(tmp_path), "--run-for", "0"])
    err = capsys.readouterr().err
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err


def test_controller_refuses_a_model_that_does_not_fit_the_building(tmp_path, capsys):
    if MODEL is None:
        pytest.skip("no models/default.onnx yet")
    (tmp_path / "big.toml").write_text("n_floors = 20\nn_elevators = 5\n")
    code = cli.main(["controller", "--policy", str(MODEL), "--config", str(tmp_path / "big.toml"),
                     "--run-for", "0"])
    err = capsys.readouterr().err
    assert code == 2 and "does not match the building" in err and len(err.strip().splitlines()) == 1


def _scrape(port: int) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as r:
        return r.read().decode()


def _value(text: str, prefix: str) -> float:
    lines = [line for line in text.splitlines() if line.startswith(prefix)]
    assert lines, prefix
    return float(lines[0].rsplit(" ", 1)[1])


def test_prometheus_metrics_and_json_logs(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cport, bport = free_port(), free_port()
    run = [sys.executable, "-m", "liftshield.cli"]
    building = subprocess.Popen(run + ["building", "--building-id", "m1", "--listen", endpoint,
                                       "--speed", "25", "--steps", "100", "--quiet",
                                       "--metrics-port", str(bport), "--log-format", "json"],
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    controller = subprocess.Popen(run + ["controller", "--policy", "etd", "--connect", endpoint,
                                         "--metrics-port", str(cport), "--log-format", "json",
                                         "--run-for", "30"],
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        until = time.monotonic() + 60
        while True:  # scrape both while the episode runs
            try:
                ctext, btext = _scrape(cport), _scrape(bport)
                if _value(btext, "liftshield_building_commands_applied_total") >= 20:
                    break
            except (OSError, AssertionError):
                pass
            assert time.monotonic() < until, "no metrics"
            time.sleep(0.2)
        assert _value(ctext, 'liftshield_controller_commands_total{building="m1"}') > 0
        assert _value(ctext, "liftshield_controller_decision_seconds_count") > 0
        assert _value(ctext, 'liftshield_controller_model_info{model_id="etd"}') == 1
        assert "liftshield_controller_rejected_total" in ctext
        assert _value(btext, "liftshield_building_round_trip_seconds_count") >= 20
        assert _value(btext, "liftshield_building_local_control") == 0
        assert 'liftshield_building_wait_seconds{stat="p95"}' in btext
        assert building.wait(60) == 0
    finally:
        for p in (building, controller):
            if p.poll() is None:
                p.kill()
            p.wait(10)
    logs = [json.loads(line) for line in building.stderr.read().splitlines() if line.strip()]
    logs += [json.loads(line) for line in controller.stderr.read().splitlines() if line.strip()]
    assert {"controller found", "building done", "controller ready", "serving building"} <= \
        {entry["msg"] for entry in logs}
    done = next(e for e in logs if e["msg"] == "building done")
    # Real time at 25x: on a busy machine a 64 ms deadline is sometimes missed, and then served
    # locally; every step is one or the other.
    assert done["commands_applied"] + sum(done["local_fallback"].values()) == 100
    assert done["commands_applied"] >= 50 and done["level"] == "info"


def test_status_command_reads_the_controller_over_zenoh(capsys):
    port = free_port()
    with open_session(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"])) as s, \
            open_session(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"])) as b:
        node = ControllerNode(s, PolicySource("nearest"), None)
        worker = node.start()
        try:
            for bid in ("north", "south"):
                BuildingNode(b, BuildingConfig(), BuildingOptions(
                    building_id=bid, steps=5, speed=None, deadline_s=5.0, wait_controller_s=10.0)).run()
            assert cli.main(["status", "--connect", f"tcp/127.0.0.1:{port}"]) == 0
            lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
            assert sorted(x["building_id"] for x in lines) == ["north", "south"]
            assert all(x["commands"] == 5 and x["policy"] == "nearest" for x in lines)
            assert cli.main(["status", "--connect", f"tcp/127.0.0.1:{port}", "--building", "west",
                             "--timeout", "0.5"]) == 1
        finally:
            node.stop()
            worker.join(5)


# -- item 6 of issue 10: status in the peer setup, --connect, the systemd units --------------------

def test_status_reaches_the_controller_in_the_documented_peer_setup(tmp_path):
    """The building listens, the controller connects (docs/operations.md), and `status --connect`
    the building's endpoint: a peer does not forward another peer's query, so status opens as a
    client (before: `no controller answered`, exit 1)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = [sys.executable, "-m", "liftshield.cli"]
    building = subprocess.Popen(run + ["building", "--building-id", "peer1", "--listen", endpoint,
                                       "--speed", "20", "--steps", "100", "--quiet"],
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
    controller = subprocess.Popen(run + ["controller", "--policy", "etd", "--connect", endpoint,
                                         "--run-for", "30"],
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        until, status = time.monotonic() + 20, None
        while time.monotonic() < until:
            status = subprocess.run(run + ["status", "--connect", endpoint, "--timeout", "1"],
                                    capture_output=True, text=True, timeout=30)
            if status.returncode == 0:
                break
            time.sleep(0.2)
        assert status.returncode == 0, status.stderr
        line = json.loads(status.stdout.splitlines()[0])
        assert line["building_id"] == "peer1" and line["commands"] > 0
    finally:
        for p in (building, controller):
            if p.poll() is None:
                p.kill()
            p.wait(10)
    # peer mode is the trusted-host mode, and each service says so once, at startup
    for p in (building, controller):
        assert p.stderr.read().count("trusted-host mode") == 1


def test_connect_and_listen_replace_the_files_endpoints():
    """One rule (docs/operations.md): the command line wins over --zenoh-config, list for list;
    everything else in the file stays."""
    from liftshield.controller.session import endpoints_of, mode_of

    site = str(DEPLOY / "zenoh" / "site-client.json5")
    conf = zenoh_config(connect=["tcp/127.0.0.1:7999"], config_file=site)
    assert endpoints_of(conf, "connect") == ["tcp/127.0.0.1:7999"]
    assert mode_of(conf) == "client"
    assert endpoints_of(zenoh_config(config_file=site), "connect") == [
        "tcp/10.0.0.10:7447", "tcp/10.0.0.11:7447"]
    # a peer listens only where told: zenoh's default would be tcp/[::]:0, every interface
    assert endpoints_of(zenoh_config(connect=["tcp/127.0.0.1:7999"]), "listen") == []


def test_a_peer_with_only_connect_accepts_nothing():
    """Before: a controller started with --connect alone also listened on a random port on
    every interface, where anyone could reach it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(zenoh_config(listen=[endpoint])), \
            open_session(zenoh_config(connect=[endpoint])) as s:
        pid = str(os.getpid())
        inode_of = {}
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inode_of[target[8:-1]] = fd
        listening = []
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            for row in Path(table).read_text().splitlines()[1:]:
                cols = row.split()
                if cols[3] == "0A" and cols[9] in inode_of:  # 0A: LISTEN
                    listening.append(int(cols[1].rsplit(":", 1)[1], 16))
        assert listening == [int(endpoint.rsplit(":", 1)[1])], listening
        assert s.info.zid()


UNITS = sorted((DEPLOY / "services").glob("*.service"))


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.name)
def test_systemd_units_are_hardened(unit):
    text = unit.read_text()
    settings = dict(line.split("=", 1) for line in text.splitlines()
                    if "=" in line and not line.startswith(("#", " ")))
    assert settings.get("User") == "liftshield" or settings.get("DynamicUser") == "yes"
    for key, value in [("NoNewPrivileges", "yes"), ("ProtectSystem", "strict"),
                       ("ProtectHome", "yes"), ("PrivateTmp", "yes"), ("CapabilityBoundingSet", ""),
                       ("Restart", "always"), ("StartLimitIntervalSec", "0")]:
        assert settings.get(key) == value, (key, settings.get(key))
    # before: RestartPreventExitStatus=2 left the controller down after a bad model swap
    assert "RestartPreventExitStatus" not in settings
    assert "--zenoh-config /etc/liftshield/" in text


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_systemd_units_verify(tmp_path):
    names = []
    for unit in UNITS:  # the binary is /opt/liftshield/bin/liftshield once installed
        (tmp_path / unit.name).write_text(unit.read_text().replace(
            "/opt/liftshield/bin/liftshield", shutil.which("true")))
        names.append(str(tmp_path / unit.name.replace("@.", "@lobby-a.")))
    done = subprocess.run(["systemd-analyze", "verify", *names], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    assert done.returncode == 0 and not done.stderr.strip(), done.stderr
