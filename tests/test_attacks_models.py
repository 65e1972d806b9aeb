"""Issue 10 item 4, attacked against the real controller: a model with no manifest, a graph whose
real input disagrees with its metadata, a file replaced on disk under a running controller. Each
test shows the attack fail and prints its figure (`ATTACK ...`)."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import time
import urllib.request

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from liftshield.controller.session import free_port
from liftshield.sim.config import BuildingConfig

from tests.attack_harness import MODEL, cli, controller, known, report, run_building, session, status


def _manifest(path) -> None:
    data = path.read_bytes()
    path.with_name(path.stem + ".manifest.json").write_text(json.dumps(
        {"model": path.name, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}))


def _start(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(cli("controller", *known(args), "--run-for", "0.5"), capture_output=True,
                          text=True, timeout=60)


def test_a_model_with_no_manifest_is_refused_unless_allowed(tmp_path):
    model = tmp_path / "m.onnx"
    shutil.copy(MODEL, model)  # no manifest beside it
    refused = _start("--policy", str(model))
    allowed = _start("--policy", str(model), "--allow-unverified", "--log-level", "warning")
    report("no_manifest", exit_code=refused.returncode, allowed_exit=allowed.returncode,
           said=refused.stderr.strip()[-120:])
    assert refused.returncode == 2 and "no manifest" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    assert allowed.returncode == 0 and "verified=False" in allowed.stderr


def _mismatched(path) -> None:
    """A graph whose metadata says obs_dim 56 (v2, 10 floors, 3 cars), declares its last input
    axis symbolic, and really takes 50 values: it loads, and fails every decision after."""
    meta = {k.key: k.value for k in onnx.load(str(MODEL)).metadata_props}
    w = numpy_helper.from_array(np.zeros((50, 10), np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["q_values"])], "mismatched",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 3, "d"])],
        [helper.make_tensor_value_info("q_values", TensorProto.FLOAT, ["batch", 3, 10])], [w])
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(path))
    _manifest(path)  # verified bytes: the graph itself is what is wrong


def test_a_graph_that_disagrees_with_its_metadata_is_refused_at_load(tmp_path):
    model = tmp_path / "mismatched.onnx"
    _mismatched(model)
    started = _start("--policy", str(model))
    errors = None
    if started.returncode == 0:  # an older build: measure what it costs once running
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        with controller(endpoint, "--policy", str(model)):
            summary = run_building(endpoint, "g1", 30)
            with session(endpoint) as s:
                errors = status(s, "g1")["g1"]["policy_errors"]
        errors = f"{errors}/{summary['states']}"
    report("mismatched_graph", exit_code=started.returncode, policy_errors=errors,
           said=started.stderr.strip()[-160:])
    assert started.returncode == 2 and "graph refuses an input" in started.stderr, started.stderr


def _other_model(path) -> None:
    """Another valid model of the same shape: the shipped one with its weights scaled."""
    m = onnx.load(str(MODEL))
    init = m.graph.initializer[0]
    init.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(init) * -1.0, init.name))
    onnx.save(m, str(path))


def _metric_lines(port: int, name: str) -> list[str]:
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    return [line for line in text.splitlines() if line.startswith(name + "{")]


def test_a_file_replaced_on_disk_is_not_picked_up(tmp_path):
    model = tmp_path / "m.onnx"
    shutil.copy(MODEL, model)
    _manifest(model)
    served = hashlib.sha256(model.read_bytes()).hexdigest()[:12]
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    with controller(endpoint, "--policy", str(model), "--metrics-port", str(port)):
        a = run_building(endpoint, "a1", 10)
        _other_model(tmp_path / "swap.onnx")
        (tmp_path / "swap.onnx").replace(model)  # swapped under the running controller
        swapped = hashlib.sha256(model.read_bytes()).hexdigest()[:12]
        # a new building config: the moment an older build reloaded the file
        b = run_building(endpoint, "b2", 10, config=BuildingConfig(capacity=6))
        with session(endpoint) as s:
            st = status(s)
        lines = _metric_lines(port, "liftshield_controller_building_model_info")
    ids = {bid: st[bid]["model_id"] for bid in ("a1", "b2")}
    report("file_swapped", served=served, on_disk=swapped, reported=ids,
           policy_errors=[st[b]["policy_errors"] for b in ("a1", "b2")],
           applied=[a["commands_applied"], b["commands_applied"]])
    assert swapped != served
    assert ids == {"a1": served, "b2": served}, ids
    assert sorted(lines) == sorted(f'liftshield_controller_building_model_info{{building="{b}",'
                                   f'model_id="{served}"}} 1.0' for b in ("a1", "b2")), lines
