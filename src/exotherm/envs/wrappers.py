"""Wrappers around the Gymnasium environment."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


class SafetyGymnasiumWrapper(gym.Wrapper):
    """Safety-Gymnasium's step API: (obs, reward, cost, terminated, truncated, info)."""

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, info["cost"], terminated, truncated, info
