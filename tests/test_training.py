"""The trainer: a short run (finite loss, checkpoint round-trip, resume), seeded determinism,
the replay/n-step mechanics, the imitation warm start and the CLI's bad-input cases."""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from liftshield.cli import main
from liftshield.errors import UsageError
from liftshield.sim.config import BuildingConfig
from liftshield.sim.evaluate import TRAIN_SEED_BASE
from liftshield.training import checkpoint
from liftshield.training.config import TrainConfig, preset
from liftshield.training.dqn import Trainer
from liftshield.training.replay import NStep, Replay

SHORT = BuildingConfig(episode_steps=60)
TINY = TrainConfig(episodes=3, hidden=32, replay_size=2000, learn_starts=64, batch_size=16,
                   target_update_steps=20, validate_every=0, checkpoint_every=0)


def weights(net) -> list[np.ndarray]:
    return [p.detach().numpy().copy() for p in net.parameters()]


def test_short_run_learns_with_finite_loss_and_round_trips(tmp_path):
    trainer = Trainer(TINY, SHORT)
    summary = trainer.train(tmp_path, save=lambda t: checkpoint.save(t, tmp_path / "checkpoint.pt"))
    assert summary["episodes"] == 3 and summary["env_steps"] == 180 and summary["updates"] > 0
    records = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    train = [r for r in records if r["phase"] == "train"]
    assert [r["episode"] for r in train] == [0, 1, 2]
    assert all(r["seed"] >= TRAIN_SEED_BASE for r in train)
    losses = [r["loss"] for r in train if r["updates"]]
    assert losses and all(np.isfinite(losses)) and losses[-1] > 0
    data = checkpoint.load(tmp_path / "checkpoint.pt")
    assert data["episode"] == 3 and data["train_config"] == TINY
    net = checkpoint.load_net(data, tmp_path, which="final")
    for a, b in zip(weights(net), weights(trainer.net)):
        np.testing.assert_array_equal(a, b)
    resumed = checkpoint.restore(data, tmp_path / "checkpoint.pt", replace(TINY, episodes=4))
    assert resumed.replay.size == trainer.replay.size and resumed.updates == trainer.updates
    resumed.train(tmp_path)
    assert resumed.episode == 4


def test_resume_continues_exactly_like_an_uninterrupted_run(tmp_path):
    whole = Trainer(replace(TINY, episodes=4), SHORT)
    whole.train(tmp_path / "whole")
    first = Trainer(replace(TINY, episodes=2), SHORT)
    first.train(tmp_path / "part", save=lambda t: checkpoint.save(t, tmp_path / "part" / "checkpoint.pt"))
    data = checkpoint.load(tmp_path / "part" / "checkpoint.pt")
    rest = checkpoint.restore(data, tmp_path / "part" / "checkpoint.pt", replace(TINY, episodes=4))
    rest.train(tmp_path / "part")
    for a, b in zip(weights(whole.net), weights(rest.net)):
        np.testing.assert_array_equal(a, b)


def test_same_seed_same_weights_other_seed_differs(tmp_path):
    runs = []
    for seed in (3, 3, 4):
        t = Trainer(replace(TINY, seed=seed, episodes=2), SHORT)
        t.train(tmp_path / str(len(runs)))
        runs.append(weights(t.net))
    assert all(np.array_equal(a, b) for a, b in zip(runs[0], runs[1]))
    assert not all(np.array_equal(a, b) for a, b in zip(runs[0], runs[2]))


def test_imitation_warm_start_keeps_demonstrations_and_moves_toward_etd(tmp_path):
    cfg = replace(TINY, episodes=1, demo_episodes=2, pretrain_steps=150, n_step=3, double_dqn=True,
                  huber=True, reward_scale=0.1, validate_every=1, validate_episodes=1)
    trainer = Trainer(cfg, SHORT)
    trainer.train(tmp_path)
    assert trainer.replay.reserved == 2 * 60  # the demonstrations, frozen at the front
    records = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    phases = [r["phase"] for r in records]
    assert phases[:3] == ["baseline", "pretrain", "validate"]
    assert np.isfinite(records[1]["loss"]) and trainer.best_state is not None


def test_rollout_teacher_demonstrations_are_the_teachers_own_episodes(tmp_path):
    from liftshield.training.rollout import teacher_actions

    cfg = replace(TINY, episodes=0, demo_episodes=2, pretrain_steps=5, teacher="rollout", demo_workers=2,
                  validate_every=0)
    trainer = Trainer(cfg, SHORT)
    trainer.train(tmp_path)
    assert trainer.replay.reserved == 2 * 60
    # Replayed from the pool's actions, the stored transitions are what the teacher itself does
    # on that seed, and each demonstration labels itself.
    first = teacher_actions((SHORT.model_dump_json(), trainer.pattern(0), trainer.seed_base + 500_000))
    np.testing.assert_array_equal(trainer.replay.actions[:60], np.array(first))
    np.testing.assert_array_equal(trainer.replay.expert[:60], trainer.replay.actions[:60])
    phases = [json.loads(line)["phase"] for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert "teacher" in phases
    with pytest.raises(UsageError, match="--set teacher: Input should be 'etd' or 'rollout'"):
        preset("best", teacher="oracle")


def test_nstep_folds_rewards_and_discounts():
    ns = NStep(2, 0.5)
    o = [np.full((1, 1), i, np.float32) for i in range(4)]
    assert ns.push(o[0], [0], 1.0, o[1]) == []
    (obs, _a, ret, nxt, disc, _m, _e), = ns.push(o[1], [1], 2.0, o[2])
    assert obs is o[0] and nxt is o[2] and ret == 1.0 + 0.5 * 2.0 and disc == 0.25
    tails = ns.flush(o[3])  # the cut-off tail bootstraps from the last observation
    assert [(t[2], t[4]) for t in tails] == [(2.0, 0.5)] and tails[0][3] is o[3]
    assert ns.push(o[0], [0], 1.0, o[1], None, [7]) == [] and ns.flush(o[1])[0][6] == [7]


def test_replay_never_overwrites_reserved_demonstrations():
    rp = Replay(5, 1, 2, 3)
    z = np.zeros((1, 2), np.float32)
    for r in (1.0, 2.0):
        rp.add(z, [0], r, z, 0.9)
    rp.reserve()
    for r in range(10, 20):
        rp.add(z, [1], float(r), z, 0.9)
    assert list(rp.rewards[:2]) == [1.0, 2.0] and rp.size == 5
    idx, is_demo = rp.sample(np.random.default_rng(0), 8, demo_fraction=0.5)
    assert is_demo.sum() >= 4 and (idx[is_demo] < 2).all()


def test_presets_and_bad_fields():
    assert preset("seed") == TrainConfig()  # the chapter's configuration, untouched
    seed = preset("seed")
    assert (seed.hidden, seed.replay_size, seed.batch_size, seed.lr, seed.gamma, seed.eps_decay,
            seed.target_update_steps) == (128, 50_000, 64, 1e-3, 0.99, 0.995, 100)
    with pytest.raises(UsageError, match="unknown preset"):
        preset("fastest")
    with pytest.raises(UsageError, match="--episodes"):
        preset("seed", episodes=-1)


def test_cli_train_writes_checkpoint_and_prints_speed(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["train", "--preset", "seed", "--episodes", "2", "--n-floors", "6", "--n-elevators", "2",
               "--traffic", "quiet", "--out", str(out), "--set", "learn_starts=100",
               "--set", "validate_every=0", "--set", "hidden=16"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "steps/s" in text and "s wall" in text
    assert (out / "checkpoint.pt").is_file() and (out / "replay.npz").is_file()
    # Export evaluates the model on its own building (6 floors x 2 cars), not the default one.
    assert main(["export", str(out / "checkpoint.pt"), "--out", str(out / "m.onnx"), "--eval-episodes", "1"]) == 0
    manifest = json.loads((out / "m.manifest.json").read_text())
    assert manifest["metadata"]["n_floors"] == "6" and len(manifest["evaluation"]) >= 4
    capsys.readouterr()
    # Resuming for another building shape is refused in one line.
    rc = main(["train", "--resume", str(out), "--n-floors", "10"])
    err = capsys.readouterr().err
    assert rc == 2 and "checkpoint is for 6 floors x 2 cars" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("argv, message", [
    (["train", "--preset", "nope"], "unknown preset"),
    (["train", "--traffic", "rush"], "unknown pattern"),
    (["train", "--set", "gamma"], "--set"),
    (["train", "--set", "double_dqn=maybe"], "--set double_dqn: Input should be a valid boolean"),
    (["train", "--episodes", "-1"], "--episodes"),
    (["train", "--set", "obs_version=3"], "--set obs_version: must be one of 1, 2, got 3"),
])
def test_cli_train_bad_flags(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_corrupt_or_truncated_checkpoint_is_one_line(tmp_path, capsys):
    trainer = Trainer(replace(TINY, episodes=1), SHORT)
    good = tmp_path / "good.pt"
    checkpoint.save(trainer, good)
    blob = good.read_bytes()
    cases = {"truncated.pt": blob[: len(blob) // 2], "garbage.pt": b"not a checkpoint at all"}
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    torch.save({"format": "something-else"}, tmp_path / "foreign.pt")
    for name in (*cases, "foreign.pt", "missing.pt"):
        rc = main(["export", str(tmp_path / name), "--out", str(tmp_path / "m.onnx")])
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1, (name, err)
        assert "checkpoint" in err
    # Weights that do not fit the declared shape (a tampered file) are refused too.
    data = torch.load(good, weights_only=True)
    data["model"]["l1.weight"] = torch.zeros(3, 5, 5)
    data["best"] = None
    torch.save(data, tmp_path / "tampered.pt")
    with pytest.raises(UsageError, match="do not fit"):
        checkpoint.load_net(checkpoint.load(tmp_path / "tampered.pt"), "tampered.pt", "final")


def test_torch_missing_is_one_line_exit_2(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    for argv in (["train", "--episodes", "1"], ["export", "x.pt", "--out", "x.onnx"], ["report", "runs/x"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "pip install 'liftshield[train]'" in err and len(err.strip().splitlines()) == 1


def test_shield_in_the_loop_and_safe_action_mask(tmp_path):
    from liftshield.shield import safe_actions

    cfg = replace(TINY, episodes=2, shield_in_loop=True, safe_action_mask=True, validate_every=2,
                  validate_episodes=1)
    trainer = Trainer(cfg, SHORT)
    summary = trainer.train(tmp_path)
    assert summary["updates"] > 0 and np.isfinite(trainer.best_score)
    rp = trainer.replay
    assert not rp.next_mask[: rp.size].all()  # the shield did force some cars to a single floor
    # Acting inside the mask never proposes a floor the shield would repair.
    env = trainer.env("morning_rush")
    obs = env.reset(TRAIN_SEED_BASE)
    trainer.shield.reset()
    for _ in range(40):
        mask = safe_actions(env.state, trainer.shield)
        actions = trainer.act(obs, eps=0.5, mask=mask)
        assert mask[np.arange(len(actions)), actions].all()
        obs, *_ = env.step(trainer.shield.filter(env.state, actions.tolist()).targets)


def test_report_writes_plots_and_summary(tmp_path, capsys):
    cfg = replace(TINY, episodes=2, validate_every=1, validate_episodes=1)
    trainer = Trainer(cfg, SHORT)
    trainer.train(tmp_path, save=lambda t: checkpoint.save(t, tmp_path / "checkpoint.pt"))
    assert main(["report", str(tmp_path), "--episodes", "1"]) == 0
    for name in ("learning_curve.png", "waits.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    text = (tmp_path / "report.md").read_text()
    assert "## Evaluation" in text and "etd" in text and "Validation" in text
    assert main(["report", str(tmp_path / "nowhere")]) == 2


def test_dagger_labels_the_learners_states_with_etd(tmp_path):
    cfg = replace(TINY, episodes=1, demo_episodes=1, pretrain_steps=20, dagger=True)
    trainer = Trainer(cfg, SHORT)
    trainer.train(tmp_path)
    rp = trainer.replay
    demo, online = slice(0, rp.reserved), slice(rp.reserved, rp.size)
    assert (rp.expert[demo] == rp.actions[demo]).all()
    assert (rp.expert[online] >= 0).all()  # every visited state carries ETD's label
    assert (rp.expert[online] != rp.actions[online]).any()  # and the learner did not just copy it


def test_cli_resume_drops_log_records_past_the_checkpoint(tmp_path):
    out = tmp_path / "run"
    argv = ["train", "--preset", "seed", "--n-floors", "5", "--n-elevators", "2", "--out", str(out),
            "--set", "learn_starts=50", "--set", "validate_every=0", "--set", "hidden=8",
            "--set", "checkpoint_every=2", "--set", "replay_size=500"]
    assert main([*argv, "--episodes", "3"]) == 0  # checkpoints after episodes 2 and 3
    ckpt = out / "checkpoint.pt"
    data = checkpoint.load(ckpt)
    trainer = checkpoint.restore(data, ckpt)
    trainer.episode = 2  # as if the run had died after episode 3 but before its last checkpoint
    checkpoint.save(trainer, ckpt)
    assert main(["train", "--resume", str(out), "--episodes", "4"]) == 0
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in records if r["phase"] == "train"] == [0, 1, 2, 3]
    assert [r["phase"] for r in records].count("done") == 1
