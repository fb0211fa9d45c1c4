"""The concept masks in `info` are the concept objects' pixels of the observed image."""

import numpy as np

from conftest import make


def frame_with_concept_in_view(env, seed, max_steps=150):
    """Follows the scripted solve until a concept mask is non-empty; returns that observation."""
    obs, info = env.reset(seed=seed)
    for _ in range(max_steps):
        if info["masks"].any():
            return obs, info
        obs, _, _, _, info = env.step(env.unwrapped.scripted_action())
    raise AssertionError(f"no concept pixel in view within {max_steps} scripted steps")


def test_masks_are_the_pixels_of_the_concept_object_ids(task):
    env = make(task)
    obs, info = frame_with_concept_in_view(env, seed=0)
    rgb, ids = env.unwrapped.id_frame()
    # The same state drawn again gives the observed image, so `ids` label the observed pixels.
    np.testing.assert_array_equal(rgb, obs)
    object_ids = env.unwrapped.concept_object_ids
    assert len(object_ids) == len(info["concepts"]) == info["masks"].shape[0]
    for c, concept_ids in enumerate(object_ids):
        np.testing.assert_array_equal(info["masks"][c], np.isin(ids, concept_ids), err_msg=info["concepts"][c])


def test_the_lift_cube_mask_covers_the_red_pixels():
    # The cube is the only red object (robosuite's red wood, mean colour 0.72, 0.24, 0.28; its
    # faces away from the lights get the 0.1 ambient only): a flipped, transposed or shifted mask
    # would miss it.
    env = make("lift")
    obs, info = frame_with_concept_in_view(env, seed=0)
    rgb = obs.astype(np.int32)
    red = (2 * rgb[..., 0] > 3 * np.maximum(rgb[..., 1], rgb[..., 2])) & (rgb[..., 0] > 10)
    mask = info["masks"][0]
    assert info["concepts"] == ["cube"]
    assert mask.sum() >= 20, f"only {mask.sum()} cube pixels in view"
    assert red[mask].mean() > 0.9, f"{red[mask].mean():.2f} of the mask is red"
    assert red[~mask].mean() < 0.005, f"{red[~mask].sum()} red pixels outside the mask"


def test_the_handle_comes_into_view_on_the_microwave_approach():
    env = make("microwave")
    _, info = env.reset(seed=0)
    counts = [info["masks"][0].sum()]
    for _ in range(60):
        _, _, _, _, info = env.step(env.unwrapped.scripted_action())
        counts.append(info["masks"][0].sum())
    assert max(counts) > 100, f"handle pixels along the approach: {counts}"
