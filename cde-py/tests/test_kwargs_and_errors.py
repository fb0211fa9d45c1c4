"""Env kwargs reach the Rust config; Rust errors arrive as Python exceptions with their message."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from cde_rs import CdeEnv
from conftest import make


def test_episode_steps_sets_the_truncation():
    env = make("knob", episode_steps=3)
    env.reset(seed=0)
    flags = [env.step(np.zeros(4, np.float32))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]


def test_image_size_sets_the_frame_and_masks():
    env = make("lift", image_size=48, render_mode="rgb_array")
    assert env.observation_space.shape == (48, 48, 3)
    obs, info = env.reset(seed=0)
    assert obs.shape == (48, 48, 3) and info["masks"].shape == (1, 48, 48)
    check_env(env.unwrapped, skip_render_check=True)


def test_a_nan_action_is_a_value_error_naming_the_index():
    env = make("microwave")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action component 2 is NaN, which is not finite"):
        env.step(np.array([0.0, 0.5, np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match=r"action component 0 is inf"):
        env.step(np.array([np.inf, 0.0, 0.0, 0.0], np.float32))
    # The env is unharmed and steps on.
    env.step(np.zeros(4, np.float32))


def test_a_wrong_action_shape_is_a_value_error():
    env = make("microwave")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\) but the env expects \(4,\)"):
        env.step(np.zeros(3, np.float32))


def test_bad_kwargs_name_the_field():
    with pytest.raises(ValueError, match=r"unknown field `episode_length`.*episode_steps"):
        make("microwave", episode_length=10)
    with pytest.raises(ValueError, match=r"unknown variant `shaped`"):
        make("microwave", shaping="shaped")
    with pytest.raises(ValueError, match=r"env config field `episode_steps`: must be at least 1"):
        make("microwave", episode_steps=0)
    with pytest.raises(ValueError, match=r"unknown task `oven`; valid tasks are"):
        CdeEnv("oven")
    with pytest.raises(ValueError, match=r"render_mode 'human' is not supported"):
        CdeEnv("microwave", render_mode="human")


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match=r"call reset\(seed\) first"):
        CdeEnv("switch").step(np.zeros(4, np.float32))
    # Through gymnasium.make, OrderEnforcing says so first.
    with pytest.raises(gym.error.ResetNeeded):
        make("switch").step(np.zeros(4, np.float32))


def test_unknown_reset_options_are_refused():
    with pytest.raises(ValueError, match=r"unknown reset options \['level'\]"):
        make("switch").reset(seed=0, options={"level": 2})
