"""Gymnasium registration of ``exotherm/UnstableCSTR-v0``."""

from __future__ import annotations

import inspect

import gymnasium as gym

ENV_ID = "exotherm/UnstableCSTR-v0"


def register_envs() -> None:
    """Register the environment once (safe to call repeatedly)."""
    if ENV_ID not in gym.registry:
        extra = {}
        if "vector_entry_point" in inspect.signature(gym.register).parameters:  # gymnasium >= 1.0 (not 0.28)
            extra["vector_entry_point"] = "exotherm.envs.vector_env:CSTRVectorEnv"
        gym.register(
            id=ENV_ID,
            entry_point="exotherm.envs.cstr_env:UnstableCSTREnv",
            # No max_episode_steps: the task's `horizon` (300 by default) ends episodes with
            # truncated=True, so that gym.make(..., horizon=500) gives 500-step episodes.
            **extra,
        )
