"""N envs of one CDE task as a ``gymnasium.vector.VectorEnv``, backed by one Rust ``BatchEnv``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cde_rs import _native
from cde_rs._kwargs import config_json
from cde_rs.env import SEED_LIMIT, action_space, observation_space, unpack_observations


class CdeVectorEnv(VectorEnv):
    """``num_envs`` envs of one task stepped together: the physics of all envs runs in parallel
    (rayon) and every step draws all of them in one render batch.

    It behaves as ``gymnasium.vector.SyncVectorEnv`` over :class:`cde_rs.CdeEnv` with the same
    arguments does, frame for frame (the tests hold the two equal): ``reset(seed=s)`` seeds env
    ``i`` with ``s + i`` (or a list of seeds, one per env), each env keeps its own ``np_random``
    for the seeds of later resets, and the infos are Gymnasium's vector infos (``info["masks"]``
    is ``[N, C, H, W]`` bool, with ``info["_masks"]``). ``autoreset_mode`` is
    ``AutoresetMode.NEXT_STEP`` (Gymnasium's default), ``SAME_STEP`` (with ``final_obs`` and
    ``final_info``) or ``DISABLED`` (reset ended envs with ``options={"reset_mask": ...}``).

    Keyword arguments are those of :class:`cde_rs.CdeEnv`. ``render()`` returns one wrist image
    per env.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12.5, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        task: str = "microwave",
        render_mode: str | None = None,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        episode_steps: int | None = None,
        shaping: str | None = None,
        image_size: int | None = None,
        **config: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} is not supported; use None or 'rgb_array'")
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.render_mode = render_mode
        self.task = task
        self.num_envs = int(num_envs)
        self._native = _native.NativeVecEnv(
            task,
            config_json(episode_steps=episode_steps, shaping=shaping, image_size=image_size, **config),
            self.num_envs,
        )
        self.concepts: tuple[str, ...] = tuple(self._native.concepts)
        self.metadata = {
            **self.metadata,
            "render_fps": 1.0 / self._native.control_period_s,
            "autoreset_mode": self.autoreset_mode,
        }
        height, width = self._native.image_size
        self.single_observation_space = observation_space(height, width)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._env_np_random: list[np.random.Generator | None] = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._last_rgb: np.ndarray | None = None

    @property
    def episode_steps(self) -> int:
        """Steps per episode before ``truncated``."""
        return self._native.episode_steps

    def _episode_seed(self, index: int, seed: int | None) -> int:
        """The Rust seed of env ``index``'s next episode, as ``CdeEnv.reset(seed=seed)`` picks it."""
        if seed is not None or self._env_np_random[index] is None:
            self._env_np_random[index], _ = seeding.np_random(seed)
        if seed is None:
            return int(self._env_np_random[index].integers(SEED_LIMIT))
        if not 0 <= seed < 2**64:
            raise ValueError(f"seed must be in [0, 2**64), got {seed}")
        return int(seed)

    def _infos(self, native: dict[str, Any], masks: np.ndarray, ee_pos: np.ndarray) -> dict[str, Any]:
        n = self.num_envs
        success = np.asarray(native["success"], dtype=np.bool_)
        blowup = np.asarray(native.get("physics_blowup", [False] * n), dtype=np.bool_)
        concepts = np.full(n, fill_value=None, dtype=object)
        for i in range(n):
            concepts[i] = list(self.concepts)
        infos: dict[str, Any] = {}
        for key, value in (
            ("success", success),
            ("masks", masks),
            ("concepts", concepts),
            ("ee_pos", ee_pos),
            ("physics_blowup", blowup),
        ):
            infos[key] = value
            infos[f"_{key}"] = np.ones(n, dtype=np.bool_)
        return infos

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed if isinstance(seed, int) else None)
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"a list of seeds needs one per env ({n}), got {len(seeds)}")
        options = dict(options or {})
        reset_mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; CdeVectorEnv.reset takes reset_mask")
        if reset_mask is None:
            reset_mask = np.ones(n, dtype=np.bool_)
        else:
            reset_mask = np.asarray(reset_mask)
            if reset_mask.shape != (n,) or reset_mask.dtype != np.bool_ or not reset_mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({n},) with a True, got {reset_mask!r}"
                )
        episode_seeds = [self._episode_seed(i, seeds[i]) if reset_mask[i] else None for i in range(n)]
        native = self._native.reset(episode_seeds)
        self._autoreset[reset_mask] = False
        rgb, masks, ee_pos = unpack_observations(native)
        self._last_rgb = rgb
        infos = self._infos(native, masks, ee_pos)
        if not reset_mask.all():
            # Gymnasium's vector infos hold the reset envs' infos only (zeros, or None, elsewhere).
            for key in [k for k in infos if not k.startswith("_")]:
                infos[key] = infos[key].copy()
                infos[key][~reset_mask] = None if infos[key].dtype == object else 0
                infos[f"_{key}"] = reset_mask.copy()
        return rgb, infos

    def step(self, actions):
        n = self.num_envs
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions have shape {actions.shape} but the vector env expects {self.action_space.shape}")
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            reset_seeds = [self._episode_seed(i, None) if self._autoreset[i] else None for i in range(n)]
        else:
            if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
                raise RuntimeError(
                    f"envs {np.flatnonzero(self._autoreset).tolist()} ended; with AutoresetMode.DISABLED reset them "
                    "with reset(options={'reset_mask': ...}) before stepping"
                )
            reset_seeds = [None] * n
        native = self._native.step(actions.ravel().tolist(), reset_seeds)
        rgb, masks, ee_pos = unpack_observations(native)
        rewards = np.asarray(native["reward"], dtype=np.float64)
        terminations = np.asarray(native["terminated"], dtype=np.bool_)
        truncations = np.asarray(native["truncated"], dtype=np.bool_)
        infos = self._infos(native, masks, ee_pos)
        ended = terminations | truncations
        if self.autoreset_mode == AutoresetMode.SAME_STEP and ended.any():
            final_obs = np.full(n, fill_value=None, dtype=object)
            final_info: dict[str, Any] = {}
            for i in np.flatnonzero(ended):
                final_obs[i] = rgb[i].copy()
                single_info = {
                    "success": bool(infos["success"][i]),
                    "masks": masks[i],
                    "concepts": list(self.concepts),
                    "ee_pos": ee_pos[i],
                    "physics_blowup": bool(infos["physics_blowup"][i]),
                }
                final_info = self._add_info(final_info, single_info, int(i))
            reset = self._native.reset([self._episode_seed(i, None) if ended[i] else None for i in range(n)])
            rgb, masks, ee_pos = unpack_observations(reset)
            infos = self._infos({**reset, "physics_blowup": np.where(ended, False, infos["physics_blowup"])}, masks, ee_pos)
            infos["final_obs"], infos["_final_obs"] = final_obs, ended.copy()
            infos["final_info"], infos["_final_info"] = final_info, ended.copy()
        else:
            self._autoreset = ended
        self._last_rgb = rgb
        return rgb, rewards, terminations, truncations, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """The wrist image of every env's current state (``render_mode="rgb_array"``), copies."""
        if self.render_mode is None:
            gym.logger.warn("render() was called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        if self._last_rgb is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        return tuple(image.copy() for image in self._last_rgb)

    # Debugging and tests: ground truth the agents never see.

    def scripted_actions(self) -> np.ndarray:
        """Every env's scripted reference action for its current state, ``[N, 4]`` float32."""
        return np.asarray(self._native.scripted_actions(), dtype=np.float32).reshape(self.num_envs, 4)

    def privileged(self, index: int) -> dict[str, Any]:
        """Ground truth of env ``index`` (see :meth:`cde_rs.CdeEnv.privileged`)."""
        return self._native.privileged(index)

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release: the envs go with the object, the renderer is shared."""
