"""Training config: validated by pydantic like the building's; unknown keys refused, one-line errors."""

from __future__ import annotations

import dataclasses

import pytest

from liftshield.errors import UsageError
from liftshield.training.config import PRESETS, TrainConfig, make_train_config, parse_sets, preset


def test_digests_of_the_presets_are_unchanged():
    # The shipped model's manifest names train config digest 8a4af1c9654ebced (the best preset).
    assert PRESETS["best"].digest() == "8a4af1c9654ebced"
    assert PRESETS["seed"].digest() == "282e9934bc09b3ea"
    assert TrainConfig.from_dict(PRESETS["best"].to_dict()) == PRESETS["best"]


def test_unknown_keys_are_refused_not_dropped():
    # Before: TrainConfig.from_dict dropped unknown keys silently (a typo'd key did nothing).
    with pytest.raises(UsageError, match=r"^training config: double_dqnn: unknown field$"):
        TrainConfig.from_dict({**PRESETS["seed"].to_dict(), "double_dqnn": True})


@pytest.mark.parametrize("data,message", [
    ({"hidden": 0}, "--set hidden: Input should be greater than or equal to 1"),
    ({"lr": "fast"}, "--set lr: Input should be a valid number"),
    ({"gamma": 1.5}, "--set gamma: Input should be less than or equal to 1"),
    ({"episodes": -1}, "--episodes: Input should be greater than or equal to 0"),
    ({"traffic": "rush"}, "--traffic: Input should be"),
    ({"batch_size": 128, "replay_size": 100}, "replay_size 100 is smaller than batch_size 128"),
    ({"demo_fraction": 2}, "--set demo_fraction: Input should be less than or equal to 1"),
])
def test_bad_values_are_one_line_naming_the_field(data, message):
    with pytest.raises(UsageError) as err:
        make_train_config(data, PRESETS["seed"])
    assert message in str(err.value) and "\n" not in str(err.value)


def test_set_values_are_typed_by_the_config():
    cfg = preset("seed", **parse_sets(["double_dqn=off", "lr=2.5e-4", "hidden=16", "teacher=rollout"]))
    assert (cfg.double_dqn, cfg.lr, cfg.hidden, cfg.teacher) == (False, 2.5e-4, 16, "rollout")
    assert dataclasses.replace(cfg, hidden=8).hidden == 8
    with pytest.raises(Exception):
        dataclasses.replace(cfg, hidden=-1)  # replace validates too


@pytest.mark.parametrize("items,message", [
    (["gamma"], "--set: expected FIELD=VALUE, got 'gamma'"),
    (["gama=0.9"], "--set gama: unknown field (known: episodes, traffic"),
    (["hidden=8", "hidden=16"], "--set hidden: given twice"),
    (["episodes=3"], "--set episodes: use --episodes"),
])
def test_set_items_are_checked(items, message):
    with pytest.raises(UsageError, match="^" + message.replace("(", r"\(").replace(")", r"\)")):
        parse_sets(items)


def test_cli_bad_set_is_one_line_exit_2(capsys):
    from liftshield.cli import main

    assert main(["train", "--set", "hidden=0"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "liftshield: error: training config: --set hidden: Input should be greater than or equal to 1"]
