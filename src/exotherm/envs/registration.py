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
            max_episode_steps=300,
        )
