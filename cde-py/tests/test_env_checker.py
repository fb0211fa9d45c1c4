"""Gymnasium's own env checker on every task, through gymnasium.make."""

import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from conftest import env_id, make


def test_check_env_passes_without_warnings(task):
    env = make(task, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.close()


def test_spaces_are_the_wrist_image_and_the_4d_action(task):
    env = make(task)
    assert env.observation_space == gym.spaces.Box(0, 255, (84, 84, 3), np.uint8)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    obs, info = env.reset(seed=0)
    assert obs.shape == (84, 84, 3) and obs.dtype == np.uint8
    assert set(info) == {"success", "masks", "concepts", "ee_pos", "physics_blowup"}
    assert info["masks"].shape == (len(info["concepts"]), 84, 84) and info["masks"].dtype == np.bool_
    assert info["ee_pos"].shape == (3,) and info["ee_pos"].dtype == np.float32
    assert env.unwrapped.spec.id == env_id(task)


def test_render_returns_the_wrist_image(task):
    env = make(task, render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(env.render(), obs)
    obs, *_ = env.step(env.action_space.sample())
    frame = env.render()
    np.testing.assert_array_equal(frame, obs)
    assert not np.shares_memory(frame, obs)
