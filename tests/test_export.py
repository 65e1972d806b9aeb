"""Export: the ONNX file passes the full checker, carries its metadata, takes any batch size and
agrees with torch (1e-5, same action) on 10,000 random and 10,000 simulator observations, for
each observation layout."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch

from liftshield.controller.onnx_policy import OnnxPolicy
from liftshield.sim.config import BuildingConfig
from liftshield.sim.dispatch import ETDDispatcher, RandomDispatcher
from liftshield.sim.building import Building
from liftshield.sim.observation import Observer
from liftshield.training import checkpoint
from liftshield.training.config import TrainConfig
from liftshield.training.dqn import Trainer
from liftshield.training.export import export, manifest_path, sha256, write_manifest

N = 10_000


@pytest.fixture(scope="module", params=[1, 2], ids=["obs-v1", "obs-v2"])
def exported(tmp_path_factory, request):
    d = tmp_path_factory.mktemp("export")
    cfg = TrainConfig(episodes=2, learn_starts=64, batch_size=32, validate_every=0, checkpoint_every=0,
                      replay_size=1000, dueling=True, obs_version=request.param)
    trainer = Trainer(cfg, BuildingConfig(episode_steps=100))
    trainer.train(d)  # a few hundred updates: weights away from their init
    checkpoint.save(trainer, d / "checkpoint.pt")
    meta = export(d / "checkpoint.pt", d / "model.onnx", which="final")
    return d / "model.onnx", trainer.net.eval(), meta


def simulator_observations(n: int, version: int) -> np.ndarray:
    config = BuildingConfig()
    out, seed = [], 0
    while len(out) < n:
        pattern = ("morning_rush", "evening_rush", "lunch_time", "quiet")[seed % 4]
        building, observer = Building(config, pattern), Observer(config, version)
        state = building.reset(seed)
        policy = (ETDDispatcher if seed % 2 else RandomDispatcher)(config)
        policy.reset(seed)
        for _ in range(config.episode_steps):
            out.append(observer.observe(state))
            building.step(policy.decide(state))
            state = building.state()
        seed += 1
    return np.stack(out[:n])


def check_parity(net, policy: OnnxPolicy, obs: np.ndarray) -> None:
    with torch.no_grad():
        q_torch = net(torch.from_numpy(obs)).numpy()
    q_ort = policy.q_values(obs)
    assert q_ort.shape == q_torch.shape == (len(obs), 3, 10)
    # 1e-5 relative (plus 1e-5 absolute near zero): Q-values here are O(100), where one float32
    # ulp is already 7.6e-6, so a purely absolute 1e-5 would test rounding, not the export.
    np.testing.assert_allclose(q_ort, q_torch, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(q_ort.argmax(axis=2), q_torch.argmax(axis=2))


def test_parity_on_random_observations(exported):
    path, net, _ = exported
    policy = OnnxPolicy(path, BuildingConfig())
    obs = np.random.default_rng(0).uniform(-1.0, 2.0, size=(N, 3, policy.observer.dim)).astype(np.float32)
    check_parity(net, policy, obs)


def test_parity_on_simulator_observations(exported):
    path, net, _ = exported
    policy = OnnxPolicy(path, BuildingConfig())
    check_parity(net, policy, simulator_observations(N, policy.version))


def test_file_passes_full_check_and_carries_metadata(exported):
    path, _net, meta = exported
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    props = {p.key: p.value for p in model.metadata_props}
    version = int(props["liftshield.obs_version"])
    dim = {1: 46, 2: 56}[version]
    assert (props["liftshield.n_floors"], props["liftshield.n_elevators"], props["liftshield.obs_dim"]) == ("10", "3", str(dim))
    assert "target floor" in props["liftshield.action_meaning"]
    assert props["liftshield.train_config_digest"] == meta["train_config_digest"]
    batch = model.graph.input[0].type.tensor_type.shape.dim[0]
    assert batch.dim_param and not batch.dim_value  # a symbolic (dynamic) batch axis
    policy = OnnxPolicy(path, BuildingConfig())
    for b in (1, 7, 513):
        assert policy.q_values(np.zeros((b, 3, dim), np.float32)).shape == (b, 3, 10)


def test_manifest_records_the_file_hash(exported, tmp_path):
    path, _net, meta = exported
    evaluation = [{"policy": "model", "traffic": "quiet", "avg_wait_s": 1.0}]
    m = write_manifest(path, meta, evaluation, "liftshield export x --out y")
    assert m == manifest_path(path)
    data = json.loads(m.read_text())
    assert data["sha256"] == sha256(path) and data["metadata"] == meta and data["evaluation"] == evaluation


def test_export_cli_writes_model_and_manifest(exported, tmp_path, capsys):
    from liftshield.cli import main

    ckpt = exported[0].parent / "checkpoint.pt"
    out = tmp_path / "m.onnx"
    assert main(["export", str(ckpt), "--out", str(out), "--eval-episodes", "1"]) == 0
    data = json.loads(manifest_path(out).read_text())
    assert data["sha256"] == sha256(out)
    assert {r["traffic"] for r in data["evaluation"]} == {"morning_rush", "evening_rush", "lunch_time", "quiet"}
