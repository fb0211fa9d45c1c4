"""One CDE task as a ``gymnasium.Env``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cde_rs import _native
from cde_rs._kwargs import config_json

#: Largest seed the Rust env takes (it seeds a ChaCha8 generator from a u64).
SEED_LIMIT = 2**63


def observation_space(height: int, width: int) -> spaces.Box:
    """The wrist image: ``height x width x 3`` uint8, row 0 at the top."""
    return spaces.Box(0, 255, (height, width, 3), np.uint8)


def action_space() -> spaces.Box:
    """``(dx, dy, dz, gripper)`` in ``[-1, 1]^4``: end-effector displacement (up to 3 cm per step for
    a component of 1) and gripper (-1 open, +1 closed)."""
    return spaces.Box(-1.0, 1.0, (4,), np.float32)


def unpack_observations(native: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rgb [N, H, W, 3] uint8, masks [N, C, H, W] bool, ee_pos [N, 3] float32)`` over the Rust
    buffers, without copying them (each call gets fresh buffers)."""
    rgb = np.frombuffer(native["rgb"], np.uint8).reshape(native["rgb_shape"])
    masks = np.frombuffer(native["masks"], np.bool_).reshape(native["masks_shape"])
    ee_pos = np.frombuffer(native["ee_pos"], np.float32).reshape(-1, 3)
    return rgb, masks, ee_pos


class CdeEnv(gym.Env[np.ndarray, np.ndarray]):
    """A CDE task simulated (Rapier) and drawn (wgpu; lavapipe without a GPU) in Rust.

    - **Observation**: the wrist image, ``Box(0, 255, (H, W, 3), uint8)`` (84 x 84 by default).
      The end-effector position is not part of it (the paper's agents see pixels only); it is in
      ``info["ee_pos"]``.
    - **Action**: ``Box(-1, 1, (4,), float32)``, ``(dx, dy, dz, gripper)``; values outside
      ``[-1, 1]`` are clipped by the env, a NaN or infinite component raises ``ValueError``
      naming its index. One ``step`` is one control period (kitchen 0.08 s, Lift 0.05 s), with
      no action repeat (DrQ-v2's is the caller's, e.g. 2).
    - **Reward**: 1 on every step whose state passes the success test (``shaping="sparse"``, the
      paper's), or with reaching and progress terms (``shaping="dense"``, a pipeline check).
    - **Episode end**: ``truncated`` after ``episode_steps`` steps (kitchen 280, Lift 250) or on
      a physics blow-up (``info["physics_blowup"]``); ``terminated`` only with
      ``terminate_on_success=True``. Gymnasium's ``TimeLimit`` is not added: the env counts.
    - **info**: ``success`` (bool), ``masks`` (``[C, H, W]`` bool, the ground-truth mask of each
      concept object, from the renderer's object ids), ``concepts`` (their names), ``ee_pos``
      (``[3]`` float32, m, world) and ``physics_blowup``.
    - **Seeding**: ``reset(seed=s)`` starts the Rust episode from seed ``s`` (the same episode as
      ``cde_envs`` gives for ``s``) and reseeds ``np_random``; ``reset()`` draws the episode seed
      from ``np_random``, so a seeded sequence of resets repeats exactly.

    Keyword arguments are the fields of ``cde_envs::EnvConfig`` (``episode_steps``, ``shaping``,
    ``reward``, ``terminate_on_success``, ``joint_noise_rad``, ``camera={...}``, ...) plus
    ``image_size`` (square frames of that many pixels); ``None`` keeps a field's default, an
    unknown name raises ``ValueError`` listing the valid ones. Nested settings are dicts of their
    fields, e.g. visual domain randomisation, off by default:
    ``randomize={"enabled": True, "camera_jitter_mm": 5.0, "light_jitter_deg": 20.0}`` (colours,
    light directions and strengths, wrist camera pose and the kettle's place, drawn per episode
    from the reset seed; see ``cde_envs::RandomizeConfig`` for every range and its unit).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12.5}

    def __init__(
        self,
        task: str = "microwave",
        render_mode: str | None = None,
        *,
        episode_steps: int | None = None,
        shaping: str | None = None,
        image_size: int | None = None,
        **config: Any,
    ) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} is not supported; use None or 'rgb_array'")
        self.render_mode = render_mode
        self.task = task
        self._native = _native.NativeEnv(
            task, config_json(episode_steps=episode_steps, shaping=shaping, image_size=image_size, **config)
        )
        self.concepts: tuple[str, ...] = tuple(self._native.concepts)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self._native.control_period_s}
        height, width = self._native.image_size
        self.observation_space = observation_space(height, width)
        self.action_space = action_space()
        self._last_rgb: np.ndarray | None = None

    @property
    def description(self) -> str:
        """The task's instruction, e.g. ``"Open the microwave door"``."""
        return self._native.description

    @property
    def episode_steps(self) -> int:
        """Steps per episode before ``truncated``."""
        return self._native.episode_steps

    @property
    def concept_object_ids(self) -> list[list[int]]:
        """The renderer's object ids behind each concept mask (see :meth:`id_frame`)."""
        return self._native.concept_object_ids

    def _info(self, native: dict[str, Any], masks: np.ndarray, ee_pos: np.ndarray) -> dict[str, Any]:
        return {
            "success": bool(native["success"][0]),
            "masks": masks[0],
            "concepts": list(self.concepts),
            "ee_pos": ee_pos[0],
            "physics_blowup": bool(native.get("physics_blowup", [False])[0]),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; CdeEnv.reset takes none")
        if seed is None:
            episode_seed = int(self.np_random.integers(SEED_LIMIT))
        elif 0 <= seed < 2**64:
            episode_seed = int(seed)
        else:
            raise ValueError(f"seed must be in [0, 2**64), got {seed}")
        native = self._native.reset(episode_seed)
        rgb, masks, ee_pos = unpack_observations(native)
        self._last_rgb = rgb[0]
        return rgb[0], self._info(native, masks, ee_pos)

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action has shape {action.shape} but the env expects (4,): (dx, dy, dz, gripper)")
        native = self._native.step(action.tolist())
        rgb, masks, ee_pos = unpack_observations(native)
        self._last_rgb = rgb[0]
        return (
            rgb[0],
            float(native["reward"][0]),
            bool(native["terminated"][0]),
            bool(native["truncated"][0]),
            self._info(native, masks, ee_pos),
        )

    def render(self) -> np.ndarray | None:
        """The wrist image of the current state (``render_mode="rgb_array"``), a copy."""
        if self.render_mode is None:
            gym.logger.warn("render() was called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        if self._last_rgb is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        return self._last_rgb.copy()

    # Debugging and tests: ground truth the agent never sees.

    def scripted_action(self) -> np.ndarray:
        """The scripted reference policy's action for the current state (it reads privileged
        state: the task object's pose, the controller target). Following it from a reset solves
        the task; use it for demonstrations and pipeline checks, never as an observation."""
        return np.asarray(self._native.scripted_action(), dtype=np.float32)

    def privileged(self) -> dict[str, Any]:
        """Ground truth of the current state: tool point, controller target, joint angles, the
        task object's coordinate and grasp point, success so far."""
        return self._native.privileged()

    def id_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The current state drawn again: ``(rgb [H, W, 3] uint8, ids [H, W] uint16)``, the object
        id of every pixel; ``info["masks"][c]`` is ``np.isin(ids, concept_object_ids[c])``."""
        frame = self._native.id_frame()
        if frame is None:
            raise RuntimeError("this env does not render (render=False); id_frame needs a renderer")
        rgb, ids = frame
        height, width = self.observation_space.shape[:2]
        return (
            np.frombuffer(rgb, np.uint8).reshape(height, width, 3),
            np.frombuffer(ids, np.uint16).reshape(height, width),
        )

    def close(self) -> None:
        """Nothing to release: the env's memory goes with the object, the renderer is shared."""
