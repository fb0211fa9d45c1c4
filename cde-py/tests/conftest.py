"""Shared fixtures of the cde_rs suite (needs the wheel installed: scripts/test-python.sh)."""

import gymnasium as gym
import numpy as np
import pytest

import cde_rs

TASKS = ["microwave", "knob", "switch", "cabinet", "lift"]


@pytest.fixture(params=TASKS)
def task(request) -> str:
    return request.param


def env_id(task: str) -> str:
    return cde_rs.ENV_IDS[task]


def make(task: str, **kwargs) -> gym.Env:
    return gym.make(env_id(task), **kwargs)


def random_actions(seed: int, steps: int, num_envs: int | None = None) -> np.ndarray:
    """Uniform actions in [-1, 1]^4, from their own generator."""
    shape = (steps, 4) if num_envs is None else (steps, num_envs, 4)
    return np.random.default_rng(seed).uniform(-1.0, 1.0, shape).astype(np.float32)
