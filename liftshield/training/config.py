"""Training hyperparameters in one dataclass, and the named presets (`--preset seed|best`).

`seed` is the source chapter's configuration, unchanged. `best` is the recipe the evaluation kept;
docs/training.md gives the ablation figures behind each of its choices. No torch here: the CLI
reads presets without importing it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields, replace

from ..errors import UsageError
from ..sim.observation import OBS_VERSIONS


@dataclass(frozen=True)
class TrainConfig:
    episodes: int = 1000
    traffic: str = "mix"  # a pattern name, "day", or "mix" (the four patterns in turn)
    seed: int = 0
    obs_version: int = 1  # observation layout (liftshield.sim.observation): 1, or 2 with ETD's advice
    # Network: one MLP per car (obs_dim -> hidden -> hidden -> n_floors), run as one batched module.
    hidden: int = 128
    dueling: bool = False
    # DQN
    replay_size: int = 50_000
    batch_size: int = 64
    lr: float = 1e-3
    gamma: float = 0.99
    n_step: int = 1
    double_dqn: bool = False
    huber: bool = False  # Huber (smooth L1) instead of squared TD error
    reward_scale: float = 1.0
    grad_clip: float = 0.0  # 0 = off
    update_every: int = 1  # environment steps per gradient step
    learn_starts: int = 1000  # transitions stored before the first gradient step
    target_update_steps: int = 100  # gradient steps between target-network copies
    eps_start: float = 1.0
    eps_end: float = 0.01
    eps_decay: float = 0.995  # multiplied in once per episode
    # Buffer pre-fill with nearest-car episodes (the chapter's option; 100 when on).
    prefill_episodes: int = 0
    # Warm start by imitation of ETD (DQfD-style): demonstrations kept in the buffer for good,
    # a large-margin loss pulls the greedy action toward ETD's while the TD loss fits the values.
    demo_episodes: int = 0
    teacher: str = "etd"  # who demonstrates: "etd", or "rollout" (ETD improved by rollouts, training/rollout.py)
    demo_workers: int = 2  # processes generating rollout-teacher demonstrations
    pretrain_steps: int = 0
    margin: float = 0.8
    margin_weight: float = 1.0
    demo_fraction: float = 0.25  # share of each batch drawn from the demonstrations
    dagger: bool = False  # ETD labels every state the learner visits (margin loss there too)
    # Shield in the loop: act through the shield and store the shielded action.
    shield_in_loop: bool = False
    safe_action_mask: bool = False  # restrict argmax (acting and bootstrapping) to safe actions
    # Validation on training-range seeds (never the evaluation seeds) keeps the best weights.
    validate_every: int = 50  # episodes; 0 = off
    validate_episodes: int = 2  # per pattern
    checkpoint_every: int = 100

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    def check(self) -> "TrainConfig":
        if self.episodes < 0:  # 0: the warm start alone (the imitation-only ablation)
            raise UsageError(f"--episodes must be non-negative, got {self.episodes}")
        if self.seed < 0:
            raise UsageError(f"--seed must be non-negative, got {self.seed}")
        if not 0 < self.gamma <= 1 or self.n_step < 1 or self.batch_size < 1 or self.replay_size < self.batch_size:
            raise UsageError("training config: need 0 < gamma <= 1, n_step >= 1, replay_size >= batch_size >= 1")
        if self.teacher not in ("etd", "rollout"):
            raise UsageError(f"training config: teacher must be etd or rollout, got {self.teacher!r}")
        if self.obs_version not in OBS_VERSIONS:
            raise UsageError(f"training config: obs_version must be one of {', '.join(map(str, OBS_VERSIONS))},"
                             f" got {self.obs_version}")
        return self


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
    if name not in PRESETS:
        raise UsageError(f"--preset: unknown preset {name!r} (known: {', '.join(PRESETS)})")
    clean = {k: v for k, v in overrides.items() if v is not None}
    return replace(PRESETS[name], **clean).check()
