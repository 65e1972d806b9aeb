"""The env adapters pass their frameworks' own API checkers; bad actions raise ValueError."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from liftshield.sim.adapters import LiftGymEnv, LiftParallelEnv
from liftshield.sim.config import BuildingConfig
from liftshield.sim.env import LiftEnv
from liftshield.sim.dispatch import ETDDispatcher
from liftshield.sim.observation import Observer, obs_dim

SMALL = BuildingConfig(episode_steps=40)


def test_pettingzoo_parallel_api():
    parallel_api_test(LiftParallelEnv(SMALL), num_cycles=60)


def test_gymnasium_env_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(LiftGymEnv(SMALL), skip_render_check=True)


def test_observation_shape_formula():
    assert obs_dim(10, 3) == 46
    env = LiftEnv(BuildingConfig(n_floors=20, n_elevators=5))
    obs = env.reset(1)
    assert obs.shape == (5, obs_dim(20, 5)) == (5, 4 + 20 + 40 + 16 + 4)
    low, high = LiftGymEnv(BuildingConfig(n_floors=20, n_elevators=5)).observation_space.low.min(), 3.0
    for _ in range(300):
        obs, *_ = env.step([9, 19, 0, 5, 12])
        assert low <= obs.min() and obs.max() <= high


@pytest.mark.parametrize("bad", [[10, 0, 0], [-1, 0, 0], [0, 0], [0.5, 0, 0], ["a", 0, 0],
                                 [float("nan"), 0, 0]])
def test_core_env_rejects_bad_targets(bad):
    env = LiftEnv()
    env.reset(0)
    with pytest.raises(ValueError, match="car|floor|targets"):
        env.step(bad)


def test_parallel_env_rejects_out_of_range_action():
    env = LiftParallelEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="elevator_1.*outside"):
        env.step({"elevator_0": 0, "elevator_1": 10, "elevator_2": 0})
    with pytest.raises(ValueError, match="no action"):
        env.step({"elevator_0": 0})


def test_gym_env_rejects_out_of_range_action():
    env = LiftGymEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside"):
        env.step(np.array([0, 0, 12]))


def test_layout_v2_is_v1_plus_etds_advice_as_a_one_hot():
    config = BuildingConfig()
    assert obs_dim(10, 3, version=2) == 56 and obs_dim(20, 5, version=2) == 84 + 20
    env, etd = LiftEnv(config, "evening_rush", obs_version=2), ETDDispatcher(config)
    v1 = Observer(config, version=1)
    obs = env.reset(3)
    for _ in range(120):
        advice = etd.decide(env.state)
        np.testing.assert_array_equal(obs[:, :46], v1.observe(env.state))
        np.testing.assert_array_equal(obs[:, 46:].argmax(axis=1), advice)
        assert obs[:, 46:].sum() == 3
        obs, *_ = env.step(advice)
    # A new episode on the same observer starts ETD's memory and the context afresh.
    fresh = LiftEnv(config, "evening_rush", obs_version=2)
    np.testing.assert_array_equal(env.reset(5), fresh.reset(5))
    with pytest.raises(ValueError, match="layout v3 is unknown"):
        Observer(config, version=3)


def test_pettingzoo_api_with_the_shields_action_mask():
    from liftshield.shield.env_mask import ShieldMask

    parallel_api_test(LiftParallelEnv(SMALL, action_mask=ShieldMask(SMALL)), num_cycles=60)


def test_action_mask_is_the_shields_safe_actions_each_step():
    from liftshield.shield import Shield, safe_actions
    from liftshield.shield.adversaries import ADVERSARIES
    from liftshield.shield.env_mask import ShieldMask

    config = BuildingConfig(episode_steps=120)
    env = LiftParallelEnv(config, "morning_rush", action_mask=ShieldMask(config))
    twin, policy = Shield(config), ADVERSARIES["run_away"](config)
    _, infos = env.reset(seed=4)
    narrowed = 0
    while env.agents:
        want = safe_actions(env.env.state, twin).astype(np.int8)
        got = np.stack([infos[a]["action_mask"] for a in env.agents])
        assert got.dtype == np.int8 and np.array_equal(got, want) and got.any(axis=1).all()
        narrowed += int((got.sum(axis=1) == 1).sum())
        targets = policy.decide(env.env.state)
        _, _, _, _, infos = env.step({a: targets[i] for i, a in enumerate(env.agents)})
    assert narrowed > 0  # the adversary drives the shield to force some cars: the mask says so


def test_parallel_env_refuses_unknown_agents_and_a_step_after_the_end():
    env = LiftParallelEnv(BuildingConfig(episode_steps=3))
    with pytest.raises(ValueError, match="call reset\\(\\) before the first step"):
        env.step({})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown agent elevator_7"):
        env.step({"elevator_0": 0, "elevator_1": 0, "elevator_2": 0, "elevator_7": 1})
    for _ in range(3):
        env.step({a: 1 for a in env.agents})
    with pytest.raises(ValueError, match="the episode is over: call reset"):
        env.step({"elevator_0": 0, "elevator_1": 0, "elevator_2": 0})
    assert env.env.building.t == 3


def test_gym_env_refuses_a_step_after_truncation():
    env = LiftGymEnv(BuildingConfig(episode_steps=3))
    env.reset(seed=0)
    for i in range(3):
        *_, truncated, _ = env.step(np.array([1, 1, 1]))
    assert truncated
    with pytest.raises(ValueError, match="truncated.*call reset"):
        env.step(np.array([1, 1, 1]))
    assert env.env.building.t == 3
    env.reset(seed=1)
    env.step(np.array([1, 1, 1]))
