"""What an operator touches: the zenoh configs of liftshield/deploy (peer and a router-based site),
the refusal of a bad model (exit 2, one line), Prometheus metrics and JSON logs."""

import json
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
