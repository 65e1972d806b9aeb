"""Checkpoint -> ONNX (dynamic batch axis, full onnx.checker pass, metadata in the file) and the
manifest beside it (sha256, metadata, evaluation results). The runner that reads these files is
liftshield.controller.onnx_policy (no torch)."""

from __future__ import annotations

import hashlib
import io
import json
import logging
import warnings
from contextlib import redirect_stdout
from datetime import datetime, timezone
from pathlib import Path

import onnx
import torch

from ..controller.onnx_policy import INPUT, META_PREFIX, OUTPUT
from ..sim.observation import obs_dim
from .checkpoint import load, load_net

ACTION_MEANING = "per car: target floor index (0 = lobby) = argmax of q_values[b, car, :]"


def metadata(data: dict, which: str) -> dict[str, str]:
    b, version = data["building"], data["obs_version"]
    return {
        "obs_version": str(version), "n_floors": str(b.n_floors), "n_elevators": str(b.n_elevators),
        "obs_dim": str(obs_dim(b.n_floors, b.n_elevators, version)), "n_actions": str(b.n_floors),
        "action_meaning": ACTION_MEANING,
        "input": f"{INPUT}: float32 [batch, n_elevators, obs_dim] (liftshield.sim.observation v{version})",
        "output": f"{OUTPUT}: float32 [batch, n_elevators, n_floors]",
        "train_config_digest": data["train_config"].digest(),
        "train_config": json.dumps(data["train_config"].to_dict(), sort_keys=True),
        "building": b.model_dump_json(),
        "weights": which if which == "final" or not data.get("best") else "best",
        "episodes": str(data["episode"]), "env_steps": str(data["env_steps"]),
    }


def export(checkpoint: str | Path, out: str | Path, which: str = "best") -> dict[str, str]:
    data = load(checkpoint)
    net = load_net(data, checkpoint, which)
    b = data["building"]
    example = torch.zeros(2, b.n_elevators, obs_dim(b.n_floors, b.n_elevators, data["obs_version"]))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # optional-op notes, not our concern
    with warnings.catch_warnings(), redirect_stdout(io.StringIO()):  # the exporter is chatty
        warnings.simplefilter("ignore")
        program = torch.onnx.export(net, (example,), input_names=[INPUT], output_names=[OUTPUT],
                                    dynamic_shapes={"obs": {0: torch.export.Dim("batch")}},
                                    dynamo=True, external_data=False, verbose=False)
    model = program.model_proto
    meta = metadata(data, which)
    del model.metadata_props[:]
    for key, value in meta.items():
        model.metadata_props.add(key=META_PREFIX + key, value=value)
    model.producer_name = "liftshield"
    onnx.checker.check_model(model, full_check=True)
    out.write_bytes(model.SerializeToString())
    return meta


def sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_manifest(model_path: str | Path, meta: dict, evaluation: list[dict] | None,
                   command: str, training: dict | None = None) -> Path:
    p = Path(model_path)
    manifest = {
        "model": p.name, "sha256": sha256(p), "bytes": p.stat().st_size,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": command, "metadata": meta, "training": training or {},
        "evaluation": evaluation or [],
    }
    path = manifest_path(p)
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    return path


def manifest_path(model_path: str | Path) -> Path:
    p = Path(model_path)
    return p.with_name(p.stem + ".manifest.json")

