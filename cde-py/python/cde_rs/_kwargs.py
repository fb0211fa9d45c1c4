"""Env kwargs to the JSON object the Rust side parses into an ``EnvConfig``."""

import json
from typing import Any

import numpy as np


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"env kwarg value {value!r} of type {type(value).__name__} is not a number, string, bool, list or dict")


def config_json(**kwargs: Any) -> str:
    """Every field of ``cde_envs::EnvConfig`` by name, plus ``image_size``; ``None`` keeps a default."""
    return json.dumps(kwargs, default=_plain)
