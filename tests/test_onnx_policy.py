"""The ONNX runner (no torch at run time): it dispatches like any policy, and a missing, corrupt,
truncated or mismatched file is refused with one line (exit 2 on the command line)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from liftshield.cli import main
from liftshield.controller.onnx_policy import OnnxPolicy
from liftshield.errors import UsageError
from liftshield.sim.config import BuildingConfig
from liftshield.sim.evaluate import run_episode

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from liftshield.training import checkpoint
    from liftshield.training.config import TrainConfig
    from liftshield.training.dqn import Trainer
    from liftshield.training.export import export

    d = tmp_path_factory.mktemp("onnx")
    trainer = Trainer(TrainConfig(episodes=1, hidden=16, replay_size=1000, validate_every=0), BuildingConfig())
    checkpoint.save(trainer, d / "checkpoint.pt")
    export(d / "checkpoint.pt", d / "model.onnx", which="final")
    return d / "model.onnx"


def rewrite_meta(src: Path, dst: Path, **changes) -> Path:
    m = onnx.load(str(src))
    props = {p.key: p.value for p in m.metadata_props}
    for k, v in changes.items():
        if v is None:
            props.pop("liftshield." + k, None)
        else:
            props["liftshield." + k] = v
    del m.metadata_props[:]
    for k, v in props.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(dst))
    return dst


def test_runs_an_episode_with_valid_targets(model):
    config = BuildingConfig()
    policy = OnnxPolicy(model, config)
    assert policy.metadata["n_floors"] == "10" and len(policy.model_id) == 12
    metrics, building = run_episode(config, "lunch_time", 3, policy)
    assert metrics.spawned > 0 and building.t == config.episode_steps + metrics.drain_steps
    q = policy.q_values(np.zeros((5, 3, 46), np.float32))
    assert q.shape == (5, 3, 10) and policy.q_values(np.zeros((3, 46), np.float32)).shape == (3, 10)
    with pytest.raises(UsageError, match="shape"):
        policy.q_values(np.zeros((5, 3, 40), np.float32))
    # Same seed, same decisions: the context estimator is reset with the episode.
    again, _ = run_episode(config, "lunch_time", 3, policy)
    assert again == metrics


def test_refuses_another_building_shape(model):
    with pytest.raises(UsageError, match="n_floors 10 \\(building/build: 12\\)"):
        OnnxPolicy(model, BuildingConfig(n_floors=12))
    with pytest.raises(UsageError, match="n_elevators"):
        OnnxPolicy(model, BuildingConfig(n_elevators=4))


def test_refuses_missing_corrupt_truncated_and_foreign_files(model, tmp_path):
    config = BuildingConfig()
    blob = model.read_bytes()
    (tmp_path / "truncated.onnx").write_bytes(blob[: len(blob) // 3])
    (tmp_path / "garbage.onnx").write_bytes(b"\x00\x01 not onnx")
    cases = {
        "missing.onnx": "cannot read",
        "truncated.onnx": "not a loadable ONNX model",
        "garbage.onnx": "not a loadable ONNX model",
    }
    rewrite_meta(model, tmp_path / "old.onnx", obs_version="0")
    cases["old.onnx"] = "observation layout v0, this build encodes v1 or v2"
    rewrite_meta(model, tmp_path / "wrong_layout.onnx", obs_version="2")  # a v1 file claiming v2
    cases["wrong_layout.onnx"] = "obs_dim 46 \\(building/build: 56\\)"
    rewrite_meta(model, tmp_path / "bare.onnx", obs_version=None, n_floors=None)
    cases["bare.onnx"] = "metadata lacks obs_version, n_floors"
    rewrite_meta(model, tmp_path / "bad.onnx", obs_dim="forty-six")
    cases["bad.onnx"] = "malformed"
    for name, message in cases.items():
        with pytest.raises(UsageError, match=message) as err:
            OnnxPolicy(tmp_path / name, config)
        assert "\n" not in str(err.value)


def test_eval_cli_accepts_the_model_and_refuses_a_mismatch(model, capsys):
    assert main(["eval", "--policy", f"{model},nearest", "--episodes", "1", "--traffic", "quiet"]) == 0
    assert str(model) in capsys.readouterr().out
    assert main(["eval", "--policy", str(model), "--episodes", "1", "--n-floors", "12"]) == 2
    err = capsys.readouterr().err
    assert "does not match the building" in err and len(err.strip().splitlines()) == 1


def test_runner_does_not_import_torch(model):
    code = ("import sys; from liftshield.controller.onnx_policy import OnnxPolicy; "
            "from liftshield.sim.config import BuildingConfig; "
            f"p = OnnxPolicy({str(model)!r}, BuildingConfig()); "
            "from liftshield.sim.evaluate import run_episode; run_episode(BuildingConfig(), 'quiet', 0, p); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_shipped_model_loads_and_dispatches():
    path = ROOT / "models" / "default.onnx"
    if not path.is_file():
        pytest.skip("models/default.onnx not built yet (make model)")
    config = BuildingConfig()
    policy = OnnxPolicy(path, config)
    metrics, _ = run_episode(config, "morning_rush", 0, policy)
    assert metrics.served > 0
