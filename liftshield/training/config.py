"""Training hyperparameters in one validated dataclass, and the named presets (`--preset seed|best`).

`seed` is the source chapter's configuration, unchanged. `best` is the recipe the evaluation kept;
docs/training.md gives the ablation figures behind each of its choices. No torch here: the CLI
reads presets without importing it.

Validated by pydantic like the building and shield configs (sim/config.py, shield/config.py):
every field is typed and bounded, unknown fields are refused, and `make_train_config` turns the
first problem into one line naming the field (or its flag). A pydantic dataclass keeps
`dataclasses.replace` (which validates again), `asdict` and `fields` working.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import asdict
from typing import Literal

from pydantic import ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic.dataclasses import dataclass

from ..errors import UsageError
from ..sim.config import PATTERNS, one_line
from ..sim.observation import OBS_VERSIONS

TRAFFIC = (*PATTERNS, "day", "mix")
# Fields with a flag of their own are named by it in errors; the rest come from --set.
FLAGS = {"episodes": "--episodes", "traffic": "--traffic", "seed": "--seed"}


@dataclass(frozen=True, config=ConfigDict(extra="forbid"))
class TrainConfig:
    episodes: int = Field(1000, ge=0)  # 0: the warm start alone (the imitation-only ablation)
    # A pattern name, "day", or "mix" (the four patterns in turn).
    traffic: Literal[TRAFFIC] = "mix"
    seed: int = Field(0, ge=0)
    obs_version: int = 1  # observation layout (liftshield.sim.observation): 1, or 2 with ETD's advice
    # Network: one MLP per car (obs_dim -> hidden -> hidden -> n_floors), run as one batched module.
    hidden: int = Field(128, ge=1)
    dueling: bool = False
    # DQN
    replay_size: int = Field(50_000, ge=1)
    batch_size: int = Field(64, ge=1)
    lr: float = Field(1e-3, gt=0)
    gamma: float = Field(0.99, gt=0, le=1)
    n_step: int = Field(1, ge=1)
    double_dqn: bool = False
    huber: bool = False  # Huber (smooth L1) instead of squared TD error
    reward_scale: float = Field(1.0, gt=0)
    grad_clip: float = Field(0.0, ge=0)  # 0 = off
    update_every: int = Field(1, ge=1)  # environment steps per gradient step
    learn_starts: int = Field(1000, ge=0)  # transitions stored before the first gradient step
    target_update_steps: int = Field(100, ge=1)  # gradient steps between target-network copies
    eps_start: float = Field(1.0, ge=0, le=1)
    eps_end: float = Field(0.01, ge=0, le=1)
    eps_decay: float = Field(0.995, gt=0, le=1)  # multiplied in once per episode
    # Buffer pre-fill with nearest-car episodes (the chapter's option; 100 when on).
    prefill_episodes: int = Field(0, ge=0)
    # Warm start by imitation of ETD (DQfD-style): demonstrations kept in the buffer for good,
    # a large-margin loss pulls the greedy action toward ETD's while the TD loss fits the values.
    demo_episodes: int = Field(0, ge=0)
    # Who demonstrates: "etd", or "rollout" (ETD improved by rollouts, training/rollout.py).
    teacher: Literal["etd", "rollout"] = "etd"
    demo_workers: int = Field(2, ge=1)  # processes generating rollout-teacher demonstrations
    pretrain_steps: int = Field(0, ge=0)
    margin: float = Field(0.8, ge=0)
    margin_weight: float = Field(1.0, ge=0)
    demo_fraction: float = Field(0.25, ge=0, le=1)  # share of each batch drawn from the demonstrations
    dagger: bool = False  # ETD labels every state the learner visits (margin loss there too)
    # Shield in the loop: act through the shield and store the shielded action.
    shield_in_loop: bool = False
    safe_action_mask: bool = False  # restrict argmax (acting and bootstrapping) to safe actions
    # Validation on training-range seeds (never the evaluation seeds) keeps the best weights.
    validate_every: int = Field(50, ge=0)  # episodes; 0 = off
    validate_episodes: int = Field(2, ge=1)  # per pattern
    checkpoint_every: int = Field(100, ge=0)  # 0 = at the end only
    # An arrival log (CSV time_s,origin,destination; `liftshield train --arrivals`) replayed as
    # every training episode's passengers instead of `traffic`'s, e.g. one a controller recorded
    # from a live building (`liftshield controller --record-arrivals`). Its sha256 is kept with
    # it: a run resumed on another file is refused. Validation stays on the named patterns.
    arrivals: str = Field("", max_length=4096)
    arrivals_sha256: str = Field("", max_length=64)

    @field_validator("obs_version")
    @classmethod
    def _known_layout(cls, v: int) -> int:
        if v not in OBS_VERSIONS:
            raise ValueError(f"must be one of {', '.join(map(str, OBS_VERSIONS))}, got {v}")
        return v

    @model_validator(mode="after")
    def _batch_fits(self) -> "TrainConfig":
        if self.replay_size < self.batch_size:
            raise ValueError(f"replay_size {self.replay_size} is smaller than batch_size {self.batch_size}")
        return self

    def digest(self) -> str:
        d = asdict(self)
        for k in ("arrivals", "arrivals_sha256"):  # unset: the digest runs had before the option
            if not d[k]:
                del d[k]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        """From a stored dict (a checkpoint's); unknown fields are refused, never dropped."""
        return make_train_config(data)


def make_train_config(data: dict, base: TrainConfig | None = None) -> TrainConfig:
    """`base` (default the seed preset's values) with `data` over it, validated; UsageError
    naming the first bad field, by its flag where it has one (--set FIELD otherwise)."""
    try:
        return dataclasses.replace(base, **data) if base is not None else TrainConfig(**data)
    except ValidationError as err:
        names = {f.name: FLAGS.get(f.name, f"--set {f.name}") for f in dataclasses.fields(TrainConfig)}
        raise UsageError(f"training config: {one_line(err, names)}") from None
    except TypeError as err:  # dataclasses.replace on a field name it does not know
        raise UsageError(f"training config: {err}") from None


def parse_sets(items: list[str]) -> dict[str, str]:
    """`--set FIELD=VALUE` items as {field: text}; the values are typed when the config is built."""
    out: dict[str, str] = {}
    known = [f.name for f in dataclasses.fields(TrainConfig)]
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set: expected FIELD=VALUE, got {item!r}")
        if key not in known:
            raise UsageError(f"--set {key}: unknown field (known: {', '.join(known)})")
        if key in FLAGS:  # one way to give a field
            raise UsageError(f"--set {key}: use {FLAGS[key]}")
        if key in out:
            raise UsageError(f"--set {key}: given twice")
        out[key] = value.strip()
    return out


PRESETS: dict[str, TrainConfig] = {
    # The chapter: independent DQN, shared replay 50k, batch 64, Adam 1e-3, gamma 0.99,
    # eps 1.0 -> 0.01 (x0.995 per episode), target copy every 100 steps.
    "seed": TrainConfig(),
    # Observation v2 (ETD's advice as an input), an imitation warm start of ETD with a light
    # margin, then double n-step DQN fine-tuning with a small epsilon; a batch of 128 every 4th
    # step is as good as 64 every 2nd and twice as fast. The rollout teacher (teacher="rollout")
    # is better than ETD but its student was not. docs/training.md has the ablations.
    "best": TrainConfig(
        episodes=1000, obs_version=2, double_dqn=True, n_step=3, huber=True, reward_scale=0.1, grad_clip=10.0,
        update_every=4, batch_size=128, target_update_steps=500, lr=2.5e-4, eps_start=0.05, eps_end=0.01,
        eps_decay=0.995, demo_episodes=200, pretrain_steps=8000, margin=0.1, replay_size=100_000,
        validate_every=50, validate_episodes=8),
}


def preset(name: str, **overrides) -> TrainConfig:
    """A preset with overrides (None values are skipped: flags not given), validated."""
    if name not in PRESETS:
        raise UsageError(f"--preset: unknown preset {name!r} (known: {', '.join(PRESETS)})")
    return make_train_config({k: v for k, v in overrides.items() if v is not None}, PRESETS[name])
