"""Gymnasium registration of ``exotherm/UnstableCSTR-v0``."""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "exotherm/UnstableCSTR-v0"


def register_envs() -> None:
    """Register the environment once (safe to call repeatedly)."""
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="exotherm.envs.cstr_env:UnstableCSTREnv",
            vector_entry_point="exotherm.envs.vector_env:CSTRVectorEnv",
            # No max_episode_steps: the task's `horizon` (300 by default) ends episodes with
            # truncated=True, so that gym.make(..., horizon=500) gives 500-step episodes.
        )
