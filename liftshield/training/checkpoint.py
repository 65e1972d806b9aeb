"""Checkpoints: one torch file holding the weights (final and best-on-validation), the optimiser,
counters and RNG states, the training and building configs; the replay buffer sits beside it
(replay.npz) so a resumed run continues exactly. Every problem with a file is one UsageError line.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..errors import UsageError
from ..sim.config import BuildingConfig, ConfigError, make_config
from ..sim.observation import OBS_VERSIONS, obs_dim
from .config import TrainConfig
from .dqn import Trainer, make_net

FORMAT = "liftshield-checkpoint"
FORMAT_VERSION = 1


def save(trainer: Trainer, path: Path) -> None:
    b, version = trainer.building, trainer.cfg.obs_version
    data = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "obs_version": version,
        "n_floors": b.n_floors, "n_elevators": b.n_elevators,
        "obs_dim": obs_dim(b.n_floors, b.n_elevators, version),
        "train_config": json.dumps(trainer.cfg.to_dict()), "building": b.model_dump_json(),
        "model": trainer.net.state_dict(), "target": trainer.target.state_dict(),
        "best": trainer.best_state, "best_score": trainer.best_score,
        "optimizer": trainer.opt.state_dict(),
        "episode": trainer.episode, "env_steps": trainer.env_steps, "updates": trainer.updates,
        "warm": trainer.warm, "history": json.dumps(trainer.history),
        "numpy_rng": json.dumps(trainer.rng.bit_generator.state),
        "torch_rng": torch.get_rng_state(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(data, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint under the real name
    np.savez(path.parent / "replay.npz", **trainer.replay.state_dict())


def load(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: no checkpoint file there")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds on a damaged file
        raise UsageError(f"{p}: not a readable checkpoint (corrupt or truncated: "
                         f"{type(err).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UsageError(f"{p}: not a liftshield checkpoint")
    if data.get("format_version") != FORMAT_VERSION or data.get("obs_version") not in OBS_VERSIONS:
        raise UsageError(f"{p}: checkpoint format {data.get('format_version')} / observation v"
                         f"{data.get('obs_version')}, this build reads format {FORMAT_VERSION} / "
                         + " or ".join(f"v{v}" for v in OBS_VERSIONS))
    try:
        data["building"] = make_config(json.loads(data["building"]))
        data["train_config"] = TrainConfig.from_dict(json.loads(data["train_config"]))
    except (KeyError, ValueError, TypeError, ConfigError) as err:
        raise UsageError(f"{p}: checkpoint configs unreadable ({err})") from None
    b = data["building"]
    if (data["n_floors"], data["n_elevators"]) != (b.n_floors, b.n_elevators):
        raise UsageError(f"{p}: checkpoint header and building config disagree on the shape")
    if data["obs_version"] != data["train_config"].obs_version:
        raise UsageError(f"{p}: checkpoint header and training config disagree on the observation layout")
    return data


def check_shape(data: dict, building: BuildingConfig, path) -> None:
    have = (data["n_floors"], data["n_elevators"])
    want = (building.n_floors, building.n_elevators)
    if have != want:
        raise UsageError(f"{path}: checkpoint is for {have[0]} floors x {have[1]} cars, "
                         f"the building has {want[0]} floors x {want[1]} cars")


def load_net(data: dict, path, which: str = "best"):
    """The network of a loaded checkpoint: `best` (validation) weights if kept, else final."""
    net = make_net(data["train_config"], data["building"])
    state = data["best"] if which == "best" and data.get("best") else data["model"]
    try:
        net.load_state_dict(state)
    except (RuntimeError, KeyError, TypeError) as err:
        raise UsageError(f"{path}: weights do not fit the declared network "
                         f"({str(err).splitlines()[0][:120]})") from None
    net.eval()
    return net


def restore(data: dict, path, cfg: TrainConfig | None = None) -> Trainer:
    """A Trainer continuing a checkpoint (optionally with a longer episode budget)."""
    trainer = Trainer(cfg or data["train_config"], data["building"])
    try:
        trainer.net.load_state_dict(data["model"])
        trainer.target.load_state_dict(data["target"])
        trainer.opt.load_state_dict(data["optimizer"])
    except (RuntimeError, KeyError, TypeError, ValueError) as err:
        raise UsageError(f"{path}: weights do not fit the declared network "
                         f"({str(err).splitlines()[0][:120]})") from None
    trainer.best_state, trainer.best_score = data.get("best"), float(data.get("best_score", float("inf")))
    trainer.episode, trainer.env_steps, trainer.updates = data["episode"], data["env_steps"], data["updates"]
    trainer.warm = bool(data["warm"])
    trainer.history = json.loads(data.get("history", "[]"))
    trainer.rng.bit_generator.state = json.loads(data["numpy_rng"])
    torch.set_rng_state(data["torch_rng"])
    replay = Path(path).parent / "replay.npz"
    if replay.is_file():
        try:
            with np.load(replay) as z:
                trainer.replay.load_state_dict({k: z[k] for k in z.files})
        except Exception as err:
            raise UsageError(f"{replay}: replay buffer unreadable ({type(err).__name__})") from None
    return trainer
