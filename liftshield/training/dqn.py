"""The training loop, top to bottom: independent DQN over a shared replay, one Q-network per car
(batched), global reward. Optional parts, each a TrainConfig field: the observation layout,
nearest-car pre-fill, an imitation warm start from ETD or the rollout teacher (DQfD:
demonstrations kept in the buffer with a large-margin loss), DAgger, double DQN, n-step returns,
dueling heads, the shield in the loop and its safe-action mask.

Seeds: every episode the trainer plays uses a seed >= TRAIN_SEED_BASE (evaluation seeds are
below it): episodes base+i, demonstrations base+500000+j, pre-fill base+600000+j, validation
base+900000+j, where base = TRAIN_SEED_BASE + 1000000 * config.seed.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..sim.config import PATTERNS, BuildingConfig
from ..sim.dispatch import ETDDispatcher, NearestCarDispatcher
from ..sim.env import LiftEnv
from ..sim.evaluate import TRAIN_SEED_BASE, run_episode
from ..sim.observation import Observer, obs_dim
from .config import TrainConfig
from .qnet import CarsQNet
from .replay import NStep, Replay

DEMO_SEEDS, PREFILL_SEEDS, VALIDATION_SEEDS = 500_000, 600_000, 900_000


def make_net(cfg: TrainConfig, building: BuildingConfig) -> CarsQNet:
    return CarsQNet(building.n_elevators, obs_dim(building.n_floors, building.n_elevators, cfg.obs_version),
                    building.n_floors, cfg.hidden, cfg.dueling)


class GreedyPolicy:
    """A torch network as a dispatcher (validation during training; the ONNX runner is the
    deployed twin of this class)."""

    def __init__(self, net: CarsQNet, building: BuildingConfig, obs_version: int):
        self.net, self.observer = net, Observer(building, obs_version)

    def reset(self, seed: int = 0) -> None:
        self.observer.reset()

    def decide(self, state) -> list[int]:
        obs = self.observer.observe(state)
        with torch.no_grad():
            q = self.net(torch.from_numpy(obs[None]))[0]
        return q.argmax(dim=1).tolist()


class Progress:
    """One live line on stderr (rewritten in a terminal, every 10% otherwise)."""

    def __init__(self, total: int, stream=None):
        self.total, self.stream = total, stream or sys.stderr
        self.tty = self.stream.isatty()

    def show(self, rec: dict) -> None:
        i = rec["episode"] + 1
        line = (f"ep {i}/{self.total} | return {rec['return']:9.1f} | wait {rec['avg_wait_s']:5.1f}s"
                f" | eps {rec['epsilon']:.3f} | loss {rec['loss']:.4f} | {rec['steps_per_s']:5.0f} steps/s")
        if self.tty:
            self.stream.write("\r" + line)
            if i == self.total:
                self.stream.write("\n")
        elif i == self.total or i % max(1, self.total // 10) == 0:
            self.stream.write(line + "\n")
        self.stream.flush()


def arrival_log(cfg: TrainConfig, building: BuildingConfig) -> dict | None:
    """The replayed arrival log of `cfg.arrivals`, checked against the sha256 recorded with it."""
    if not cfg.arrivals:
        return None
    import hashlib

    from ..errors import UsageError
    from ..sim.traffic import load_arrival_log

    path = Path(cfg.arrivals)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as err:
        raise UsageError(f"--arrivals: cannot read {path} ({err.strerror})") from None
    if cfg.arrivals_sha256 and digest != cfg.arrivals_sha256:
        raise UsageError(f"--arrivals: {path} has sha256 {digest[:12]}, the run was trained on "
                         f"{cfg.arrivals_sha256[:12]}")
    return load_arrival_log(path, building)


class Trainer:
    def __init__(self, cfg: TrainConfig, building: BuildingConfig):
        torch.set_num_threads(1)
        torch.manual_seed(cfg.seed)
        self.cfg, self.building = cfg, building
        self.log = arrival_log(cfg, building)  # None: the patterns' own arrivals
        self.rng = np.random.default_rng(cfg.seed)
        self.net = make_net(cfg, building)
        self.target = copy.deepcopy(self.net)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        self.n_cars, self.n_actions = building.n_elevators, building.n_floors
        self.replay = Replay(cfg.replay_size, self.n_cars,
                             obs_dim(building.n_floors, self.n_cars, cfg.obs_version), self.n_actions)
        self.episode = 0  # episodes completed
        self.env_steps = self.updates = 0
        self.warm = False  # demonstrations / pre-fill done
        self.best_state: dict | None = None
        self.best_score = float("inf")
        self.history: list[dict] = []  # validation records
        # The shield filters executed actions (in the loop) and/or supplies the safe-action mask.
        self.shield = self._make_shield() if cfg.shield_in_loop or cfg.safe_action_mask else None
        self._envs: dict[str, LiftEnv] = {}

    @property
    def seed_base(self) -> int:
        return TRAIN_SEED_BASE + 1_000_000 * self.cfg.seed

    def pattern(self, i: int) -> str:
        return PATTERNS[i % len(PATTERNS)] if self.cfg.traffic == "mix" else self.cfg.traffic

    def env(self, pattern: str) -> LiftEnv:
        if pattern not in self._envs:
            self._envs[pattern] = LiftEnv(self.building, pattern, log=self.log,
                                          obs_version=self.cfg.obs_version)
        return self._envs[pattern]

    def epsilon(self, i: int) -> float:
        c = self.cfg
        return max(c.eps_end, c.eps_start * c.eps_decay ** i)

    def _make_shield(self):
        try:
            from ..shield import Shield
        except ImportError as err:
            from ..errors import UsageError

            raise UsageError(f"shield in the loop needs liftshield.shield ({err})") from None
        return Shield(self.building)

    def _mask(self, state) -> np.ndarray | None:
        if not self.cfg.safe_action_mask:
            return None
        from ..shield import safe_actions

        return safe_actions(state, self.shield)

    def validation_policy(self):
        policy = GreedyPolicy(self.net, self.building, self.cfg.obs_version)
        if self.shield is None:
            return policy
        from ..shield import ShieldedDispatcher

        return ShieldedDispatcher(policy, self.building)

    # -- acting -------------------------------------------------------------------------------
    def act(self, obs: np.ndarray, eps: float, mask: np.ndarray | None = None) -> np.ndarray:
        with torch.no_grad():
            q = self.net(torch.from_numpy(obs[None]))[0]
            if mask is not None:
                q = q.masked_fill(~torch.from_numpy(mask), -1e9)
            actions = q.argmax(dim=1).numpy()
        explore = self.rng.random(self.n_cars) < eps
        if explore.any():
            u = self.rng.random((self.n_cars, self.n_actions))
            random = (u if mask is None else u * mask).argmax(axis=1)  # uniform over allowed floors
            actions = np.where(explore, random, actions)
        return actions

    def _play(self, env: LiftEnv, seed: int, choose, learn: bool, label=None) -> tuple[float, list[float]]:
        """One episode: `choose(state, obs, mask) -> targets`; transitions go to the replay,
        with the expert's action `label(state)` beside them when given."""
        obs = env.reset(seed)
        if self.shield is not None:
            self.shield.reset()
        nstep = NStep(self.cfg.n_step, self.cfg.gamma)
        total, losses = 0.0, []
        mask = self._mask(env.state)
        for _ in range(self.building.episode_steps):
            expert = None if label is None else np.asarray(label(env.state), np.int64)
            targets = np.asarray(choose(env.state, obs, mask), dtype=np.int64)
            if self.cfg.shield_in_loop:  # the stored action is the one the building executes
                targets = np.asarray(self.shield.filter(env.state, targets.tolist()).targets, np.int64)
            next_obs, reward, _term, truncated, _res = env.step(targets)
            next_mask = self._mask(env.state)  # bootstrapping maximises over safe actions only
            total += reward
            for tr in nstep.push(obs, targets, reward, next_obs, next_mask, expert):
                self.replay.add(*tr)
            if truncated:
                for tr in nstep.flush(next_obs, next_mask):
                    self.replay.add(*tr)
            obs, mask = next_obs, next_mask
            if learn:
                self.env_steps += 1
                c = self.cfg
                if self.replay.size >= c.learn_starts and self.env_steps % c.update_every == 0:
                    losses.append(self.update())
        return total, losses

    # -- learning -----------------------------------------------------------------------------
    def update(self) -> float:
        c, rp = self.cfg, self.replay
        idx, _is_demo = rp.sample(self.rng, c.batch_size, c.demo_fraction)
        obs = torch.from_numpy(rp.obs[idx])
        actions = torch.from_numpy(rp.actions[idx]).unsqueeze(2)
        reward = torch.from_numpy(rp.rewards[idx]).unsqueeze(1) * c.reward_scale
        discount = torch.from_numpy(rp.discounts[idx]).unsqueeze(1)
        next_obs = torch.from_numpy(rp.next_obs[idx])
        mask = torch.from_numpy(rp.next_mask[idx])
        if c.double_dqn:  # one forward pass for both batches: fewer small-op overheads
            q_both = self.net(torch.cat([obs, next_obs]))
            q, q_online_next = q_both[: len(idx)], q_both[len(idx):].detach()
        else:
            q = self.net(obs)  # (B, n, A)
        q_taken = q.gather(2, actions).squeeze(2)
        with torch.no_grad():
            q_next = self.target(next_obs).masked_fill(~mask, -1e9)
            if c.double_dqn:
                best = q_online_next.masked_fill(~mask, -1e9).argmax(dim=2, keepdim=True)
                v_next = q_next.gather(2, best).squeeze(2)
            else:
                v_next = q_next.max(dim=2).values
            y = reward + discount * v_next
        loss = F.smooth_l1_loss(q_taken, y) if c.huber else F.mse_loss(q_taken, y)
        labels = rp.expert[idx]
        has = labels >= 0
        if c.margin_weight and has.any():
            # DQfD large-margin loss: the expert's action must beat every other by `margin`.
            e = torch.from_numpy(np.maximum(labels, 0)).unsqueeze(2)
            margins = torch.full_like(q, c.margin).scatter_(2, e, 0.0)
            gap = (q + margins).max(dim=2).values - q.gather(2, e).squeeze(2)
            loss = loss + c.margin_weight * gap[torch.from_numpy(has)].mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if c.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), c.grad_clip)
        self.opt.step()
        self.updates += 1
        if self.updates % c.target_update_steps == 0:
            self.target.load_state_dict(self.net.state_dict())
        return loss.item()

    # -- warm start ---------------------------------------------------------------------------
    def warm_start(self, log) -> None:
        c = self.cfg
        if c.prefill_episodes:
            nearest = NearestCarDispatcher(self.building)
            for j in range(c.prefill_episodes):
                self._play(self.env(self.pattern(j)), self.seed_base + PREFILL_SEEDS + j,
                           lambda state, _obs, _mask: nearest.decide(state), learn=False)
        if c.demo_episodes:
            jobs = [(self.pattern(j), self.seed_base + DEMO_SEEDS + j) for j in range(c.demo_episodes)]
            if c.teacher == "rollout":
                # The rollout teacher needs the true building and ~25 ms a step: its episodes run
                # on a process pool and come back as actions, replayed here (same seed, same
                # actions, same states), so the transitions are the teacher's own.
                from .rollout import teacher_demonstrations

                t0 = time.perf_counter()
                print(f"rollout teacher: {len(jobs)} demonstration episodes on {c.demo_workers} processes",
                      file=sys.stderr, flush=True)
                plans = teacher_demonstrations(self.building, jobs, c.demo_workers)
                log({"phase": "teacher", "episodes": len(plans), "wall_s": time.perf_counter() - t0})
                for (traffic, seed), plan in zip(jobs, plans):
                    steps = iter(plan)
                    self._play(self.env(traffic), seed, lambda _state, _obs, _mask: next(steps), learn=False)
            else:
                etd = ETDDispatcher(self.building)
                for traffic, seed in jobs:
                    etd.reset()
                    self._play(self.env(traffic), seed, lambda state, _obs, _mask: etd.decide(state), learn=False)
            n = self.replay.size
            self.replay.expert[:n] = self.replay.actions[:n]  # a demonstration labels itself
            self.replay.reserve()
            t0 = time.perf_counter()
            losses = [self.update() for _ in range(c.pretrain_steps)]
            self.target.load_state_dict(self.net.state_dict())
            log({"phase": "pretrain", "updates": c.pretrain_steps, "demo_transitions": self.replay.reserved,
                 "loss": float(np.mean(losses[-200:])) if losses else 0.0,
                 "wall_s": time.perf_counter() - t0})
            self.validate(log, label="pretrain")
        self.warm = True

    # -- validation (training-range seeds) ------------------------------------------------------
    def validate(self, log, label: str, policy=None) -> float:
        """Greedy episodes on validation seeds; keeps the best weights. With `policy` (a
        heuristic), only logs its score on the same seeds, as the yardstick."""
        baseline = policy is not None
        policy = policy or self.validation_policy()
        waits = {}
        for p in PATTERNS:
            eps = [run_episode(self.building, p, self.seed_base + VALIDATION_SEEDS + k, policy)[0]
                   for k in range(self.cfg.validate_episodes)]
            waits[p] = float(np.mean([e.avg_wait_s for e in eps]))
        score = float(np.mean(list(waits.values())))
        if baseline:
            log({"phase": "baseline", "policy": label, "score": score, "avg_wait_s": waits})
            return score
        improved = score < self.best_score
        if improved:
            self.best_score = score
            self.best_state = copy.deepcopy(self.net.state_dict())
        rec = {"phase": "validate", "at": label, "episode": self.episode, "score": score,
               "avg_wait_s": waits, "best": improved}
        self.history.append(rec)
        log(rec)
        return score

    # -- the loop -------------------------------------------------------------------------------
    def train(self, out_dir: Path, progress: Progress | None = None, save=None) -> dict:
        """Run until cfg.episodes are done; append JSONL records to out_dir/log.jsonl;
        `save(trainer)` is called every checkpoint_every episodes and at the end."""
        c = self.cfg
        out_dir.mkdir(parents=True, exist_ok=True)
        log_file = (out_dir / "log.jsonl").open("a")

        def log(rec: dict) -> None:
            log_file.write(json.dumps(rec) + "\n")
            log_file.flush()

        t0 = time.perf_counter()
        steps0 = self.env_steps
        try:
            if not self.warm:
                if c.validate_every:
                    self.validate(log, "etd", ETDDispatcher(self.building))
                self.warm_start(log)
            while self.episode < c.episodes:
                i = self.episode
                eps = self.epsilon(i)
                env = self.env(self.pattern(i))
                label = None
                if c.dagger:  # ETD labels the states the learner itself visits
                    expert = ETDDispatcher(self.building)
                    label = expert.decide
                ret, losses = self._play(env, self.seed_base + i,
                                         lambda _state, obs, mask: self.act(obs, eps, mask), learn=True,
                                         label=label)
                m = env.metrics()
                self.episode += 1
                wall = time.perf_counter() - t0
                rec = {"phase": "train", "episode": i, "seed": self.seed_base + i,
                       "traffic": self.pattern(i), "return": ret, "avg_wait_s": m.avg_wait_s,
                       "served": m.served, "spawned": m.spawned, "violations": m.violations,
                       "epsilon": eps, "loss": float(np.mean(losses)) if losses else 0.0,
                       "updates": self.updates, "env_steps": self.env_steps, "wall_s": wall,
                       "steps_per_s": (self.env_steps - steps0) / max(wall, 1e-9)}
                log(rec)
                if progress:
                    progress.show(rec)
                if c.validate_every and self.episode % c.validate_every == 0:
                    self.validate(log, label=f"episode {self.episode}")
                if save and c.checkpoint_every and self.episode % c.checkpoint_every == 0:
                    save(self)
            wall = time.perf_counter() - t0
            summary = {"phase": "done", "episodes": self.episode, "env_steps": self.env_steps,
                       "updates": self.updates, "wall_s": wall,
                       "steps_per_s": (self.env_steps - steps0) / max(wall, 1e-9),
                       "best_validation_wait_s": self.best_score}
            log(summary)
            if save:
                save(self)
            return summary
        finally:
            log_file.close()
