"""The Rust-batched vector env equals Gymnasium's SyncVectorEnv over single envs, autoresets
included."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from cde_rs import CdeEnv, CdeVectorEnv
from conftest import env_id, random_actions


def assert_same(a, b, path="value"):
    """Deep equality of observations and (vector) infos: dicts, arrays, object arrays, lists."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), f"{path}: keys {sorted(a)} vs {sorted(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{path}[{key!r}]")
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), f"{path}: {a!r} vs {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert isinstance(b, np.ndarray) and a.shape == b.shape, f"{path}: {a!r} vs {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype, f"{path}: {a!r} vs {b!r}"
        np.testing.assert_array_equal(a, b, err_msg=path)
    else:
        assert a == b, f"{path}: {a!r} vs {b!r}"


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs_across_autoresets(mode):
    num_envs, kwargs = 3, dict(task="knob", episode_steps=4)
    ours = gym.make_vec(env_id("knob"), num_envs=num_envs, autoreset_mode=mode, episode_steps=4)
    assert isinstance(ours.unwrapped, CdeVectorEnv)
    reference = SyncVectorEnv([lambda: CdeEnv(**kwargs)] * num_envs, autoreset_mode=mode)
    assert ours.observation_space == reference.observation_space
    assert ours.action_space == reference.action_space
    assert ours.metadata["autoreset_mode"] == mode
    assert_same(ours.reset(seed=10), reference.reset(seed=10))
    # 11 steps of 4-step episodes: two autoresets per env, each drawing its seed from the env's own
    # generator.
    for t, actions in enumerate(random_actions(3, 11, num_envs)):
        assert_same(ours.step(actions), reference.step(actions), f"step {t}")


def test_partial_reset_with_a_mask_and_disabled_autoreset():
    ours = CdeVectorEnv(2, "switch", autoreset_mode=AutoresetMode.DISABLED, episode_steps=2)
    reference = SyncVectorEnv([lambda: CdeEnv("switch", episode_steps=2)] * 2, autoreset_mode=AutoresetMode.DISABLED)
    assert_same(ours.reset(seed=[4, 9]), reference.reset(seed=[4, 9]))
    for actions in random_actions(0, 2, 2):
        assert_same(ours.step(actions), reference.step(actions))
    with pytest.raises(RuntimeError, match=r"envs \[0, 1\] ended; with AutoresetMode.DISABLED"):
        ours.step(np.zeros((2, 4), np.float32))
    mask = np.array([False, True])
    assert_same(ours.reset(options={"reset_mask": mask}), reference.reset(options={"reset_mask": mask}))


def test_a_nan_action_names_the_env_and_the_component():
    envs = CdeVectorEnv(3, "microwave")
    envs.reset(seed=0)
    actions = np.zeros((3, 4), np.float32)
    actions[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"^env 1: action component 2 is NaN"):
        envs.step(actions)
    with pytest.raises(ValueError, match=r"actions have shape \(2, 4\)"):
        envs.step(np.zeros((2, 4), np.float32))


def test_scripted_actions_solve_every_env_of_a_batch():
    envs = CdeVectorEnv(4, "switch")
    envs.reset(seed=0)
    solved = np.zeros(4, np.bool_)
    for _ in range(envs.episode_steps):
        _, _, _, _, info = envs.step(envs.scripted_actions())
        solved |= info["success"]
        if solved.all():
            break
    assert solved.all(), f"solved {solved}"


def test_render_gives_every_env_frame():
    envs = CdeVectorEnv(2, "lift", render_mode="rgb_array")
    obs, _ = envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2
    for frame, image in zip(frames, obs):
        np.testing.assert_array_equal(frame, image)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_envs_ending_at_different_steps_autoreset_alone(mode):
    # Scripted solves with terminate_on_success end each env at its own step (joint noise), so
    # some envs reset while the others step on.
    kwargs = dict(task="switch", terminate_on_success=True, episode_steps=150)
    ours = CdeVectorEnv(3, autoreset_mode=mode, **kwargs)
    reference = SyncVectorEnv([lambda: CdeEnv(**kwargs)] * 3, autoreset_mode=mode)
    assert_same(ours.reset(seed=0), reference.reset(seed=0))
    end_steps = set()
    for t in range(150):
        actions = ours.scripted_actions()
        result = ours.step(actions)
        assert_same(result, reference.step(actions), f"step {t}")
        ended = np.flatnonzero(result[2] | result[3])
        end_steps.update((t, int(i)) for i in ended)
        if len({t for t, _ in end_steps}) >= 2 and t > max(t for t, _ in end_steps) + 2:
            break
    assert len({t for t, _ in end_steps}) >= 2, f"envs ended at {sorted(end_steps)}: not at different steps"
