"""The five CDE tasks (Franka Kitchen Microwave, Knob, Switch, Cabinet; robosuite Lift) as Gymnasium
environments, simulated and rendered in Rust by CDE-rs.

Importing this package registers ``cde/Microwave-v0``, ``cde/Knob-v0``, ``cde/Switch-v0``,
``cde/Cabinet-v0`` and ``cde/Lift-v0``::

    import gymnasium as gym
    import cde_rs  # noqa: F401  (registers the envs)

    env = gym.make("cde/Microwave-v0", render_mode="rgb_array")
    envs = gym.make_vec("cde/Microwave-v0", num_envs=8)  # one Rust BatchEnv, one render batch

Observations are the 84x84x3 uint8 wrist image (a ``Box``); ``info`` carries ``success``, the
ground-truth concept ``masks`` (``[C, H, W]`` bool), their ``concepts`` names, ``ee_pos`` and
``physics_blowup``. See :class:`cde_rs.CdeEnv` and :class:`cde_rs.CdeVectorEnv`.
"""

import os
import stat
import sys
import tempfile


def _set_runtime_dir_if_unset() -> None:
    """Points ``XDG_RUNTIME_DIR`` at a private directory when it is unset, before any renderer exists.

    Mesa's Vulkan drivers (lavapipe included) probe for a Wayland display when the renderer's
    instance is created, and libwayland prints ``error: XDG_RUNTIME_DIR is invalid or not set in
    the environment.`` where the variable is unset (servers, containers, CI). Rendering is headless
    and never needs a display; in a private ``{tmp}/cde-rs-runtime-{uid}`` (mode 0700) no Wayland
    socket exists, so the probe fails quietly. The same as ``cde_render::set_runtime_dir_if_unset``,
    which the Rust binaries call first thing in ``main``; here it runs at import, before the
    native module is loaded or has started a thread. Nothing changes when the variable is set,
    off Linux, or when the directory exists but is not a 0700 directory of this user.
    """
    if "XDG_RUNTIME_DIR" in os.environ or not sys.platform.startswith("linux"):
        return
    uid = os.getuid()
    path = os.path.join(tempfile.gettempdir(), f"cde-rs-runtime-{uid}")
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError:
        return
    try:
        meta = os.lstat(path)
    except OSError:
        return
    if stat.S_ISDIR(meta.st_mode) and meta.st_uid == uid and stat.S_IMODE(meta.st_mode) == 0o700:
        os.environ["XDG_RUNTIME_DIR"] = path


_set_runtime_dir_if_unset()

from gymnasium.envs.registration import register, registry  # noqa: E402

from cde_rs._native import TASKS  # noqa: E402
from cde_rs.env import CdeEnv  # noqa: E402
from cde_rs.vector import CdeVectorEnv  # noqa: E402

__all__ = ["CdeEnv", "CdeVectorEnv", "ENV_IDS", "TASKS"]

#: Gymnasium id of each task id.
ENV_IDS = {
    "microwave": "cde/Microwave-v0",
    "knob": "cde/Knob-v0",
    "switch": "cde/Switch-v0",
    "cabinet": "cde/Cabinet-v0",
    "lift": "cde/Lift-v0",
}
assert sorted(ENV_IDS) == sorted(TASKS), f"the Rust task registry lists {TASKS}"

for _task, _env_id in ENV_IDS.items():
    if _env_id not in registry:
        # No max_episode_steps: the Rust env truncates at `episode_steps` itself (Gymnasium's
        # TimeLimit on top would count the same steps twice).
        register(
            id=_env_id,
            entry_point="cde_rs.env:CdeEnv",
            vector_entry_point="cde_rs.vector:CdeVectorEnv",
            kwargs={"task": _task},
        )
