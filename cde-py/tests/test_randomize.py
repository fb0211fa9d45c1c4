"""Visual domain randomisation through kwargs, and a quiet import without XDG_RUNTIME_DIR."""

import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import make

RANDOMIZE = {"enabled": True, "camera_jitter_mm": 5.0, "light_jitter_deg": 20.0}


@pytest.mark.parametrize("task", ["microwave", "lift"])
def test_randomised_resets_differ_across_seeds_and_repeat_for_one_seed(task):
    env = make(task, randomize=RANDOMIZE)
    first, info_first = env.reset(seed=1)
    first = first.copy()
    other, _ = env.reset(seed=2)
    again, info_again = env.reset(seed=1)
    assert np.array_equal(first, again), "one seed repeats its frame"
    assert np.array_equal(info_first["masks"], info_again["masks"])
    assert not np.array_equal(first, other), "two seeds draw different looks"
    plain, _ = make(task).reset(seed=1)
    assert not np.array_equal(first, plain), "randomised differs from the plain frame"


def test_randomize_off_is_the_default_frame():
    plain, _ = make("microwave").reset(seed=3)
    off, _ = make("microwave", randomize={"enabled": False, "hue_jitter_deg": 90.0}).reset(seed=3)
    assert np.array_equal(plain, off)


def test_bad_randomize_ranges_name_the_field():
    with pytest.raises(ValueError, match=r"`randomize.camera_jitter_mm`: must be >= 0"):
        make("microwave", randomize={"enabled": True, "camera_jitter_mm": -1.0})
    with pytest.raises(ValueError, match=r"unknown field `hue`"):
        make("microwave", randomize={"hue": 3})


def test_importing_and_rendering_without_xdg_runtime_dir_prints_no_mesa_error():
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
    code = (
        "import gymnasium as gym, numpy as np, cde_rs\n"
        "env = gym.make('cde/Lift-v0')\n"
        "env.reset(seed=0)\n"
        "env.step(np.zeros(4, np.float32))\n"
        "print('rendered')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "rendered" in done.stdout
    assert "XDG_RUNTIME_DIR" not in done.stderr, done.stderr
