"""The scripted reference solves reach success through the Python API (and gymnasium.make's
wrappers), with the reward and end flags the config asks for."""

import numpy as np
import pytest

from conftest import make


def scripted_episode(env, seed):
    """Runs the scripted policy from `seed` until the first success; returns the rewards and the
    last step."""
    env.reset(seed=seed)
    rewards = []
    for _ in range(env.unwrapped.episode_steps):
        obs, reward, terminated, truncated, info = env.step(env.unwrapped.scripted_action())
        rewards.append(reward)
        if info["success"] or terminated or truncated:
            break
    return np.array(rewards), (obs, reward, terminated, truncated, info)


@pytest.mark.parametrize("seed", [0, 1])
def test_scripted_policy_solves_every_task(task, seed):
    env = make(task)
    rewards, (obs, reward, terminated, truncated, info) = scripted_episode(env, seed)
    assert info["success"], f"{task} seed {seed}: no success in {len(rewards)} steps"
    # Sparse reward: 1 on the successful step, 0 before it; no early termination by default.
    assert reward == 1.0 and (rewards[:-1] == 0.0).all()
    assert not terminated and not truncated
    assert env.unwrapped.privileged()["succeeded"]


def test_terminate_on_success_ends_the_episode_as_rust_reports():
    env = make("switch", terminate_on_success=True)
    _, (_, _, terminated, truncated, info) = scripted_episode(env, 0)
    assert info["success"] and terminated and not truncated


def test_dense_shaping_pays_before_success():
    sparse, _ = scripted_episode(make("microwave", episode_steps=10), 0)
    dense, _ = scripted_episode(make("microwave", episode_steps=10, shaping="dense"), 0)
    assert (sparse == 0.0).all()
    assert (dense > 0.0).all() and (dense < 1.0).all()
