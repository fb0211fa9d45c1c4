"""A seed fixes an episode; Gymnasium's seeding semantics for seedless resets."""

import numpy as np

from conftest import make, random_actions


def rollout(env, seed, actions):
    frames, rewards, infos = [], [], []
    obs, info = env.reset(seed=seed)
    frames.append(obs)
    infos.append(info)
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        frames.append(obs)
        rewards.append(reward)
        infos.append(info)
    return np.stack(frames), np.array(rewards), infos


def test_same_seed_same_actions_give_identical_episodes(task):
    actions = random_actions(0, 20)
    a = rollout(make(task), 5, actions)
    b = rollout(make(task), 5, actions)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    for x, y in zip(a[2], b[2]):
        np.testing.assert_array_equal(x["masks"], y["masks"])
        np.testing.assert_array_equal(x["ee_pos"], y["ee_pos"])
    c = rollout(make(task), 6, actions)
    assert not np.array_equal(a[0], c[0]), "another seed starts another episode (joint noise)"


def test_seedless_resets_follow_the_seeded_generator():
    env = make("switch")
    first = [env.reset(seed=11)[0]] + [env.reset()[0] for _ in range(3)]
    again = [env.reset(seed=11)[0]] + [env.reset()[0] for _ in range(3)]
    for x, y in zip(first, again):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(first[1], first[2])


def test_a_seed_gives_the_rust_episode_of_that_seed():
    # reset(seed=s) is cde-envs' reset(s): the state does not depend on earlier episodes.
    env = make("lift")
    env.reset(seed=3)
    for action in random_actions(1, 5):
        env.step(action)
    after, _ = env.reset(seed=7)
    fresh, _ = make("lift").reset(seed=7)
    np.testing.assert_array_equal(after, fresh)
