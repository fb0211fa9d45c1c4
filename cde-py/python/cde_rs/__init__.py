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

from gymnasium.envs.registration import register, registry

from cde_rs._native import TASKS
from cde_rs.env import CdeEnv
from cde_rs.vector import CdeVectorEnv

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
