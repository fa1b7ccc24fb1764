"""``SafetyFilter(env, ...)``: the filter (the predictive safety filter) as a Gymnasium wrapper.

    env = SafetyFilter(gym.make("exotherm/UnstableCSTR-v0", mode="eval"))
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(policy(obs))
    info["filter"]  # intervened, a_rl, a, delta = |a - a_RL|, status, fallback, disturbance_seen

The policy's action is replaced by :meth:`~exotherm.safety.filter.PredictiveSafetyFilter.filter` of
it on the observation the policy saw; reward, cost and the next observation are those of the applied
action.  Without ``safety_filter`` one is built by :func:`~exotherm.safety.filter.make_safety_filter`
for the wrapped env's model and task (``filter_boundary``, ``safe_set`` and the other keywords are
its); a window-aware filter counts the steps since ``reset``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from exotherm.envs.cstr_env import check_action
from exotherm.safety.filter import make_safety_filter
from exotherm.safety.sets import resolve_safe_set


class SafetyFilter(gym.Wrapper):
    """Apply the predictive safety filter to every action; ``info["filter"]`` records what it did."""

    def __init__(self, env: gym.Env, safety_filter: Any = None, filter_boundary: str = "dp",
                 safe_set: str | None = None, **filter_kwargs: Any) -> None:
        super().__init__(env)
        safe_set = resolve_safe_set(filter_boundary, safe_set)
        if safety_filter is not None and (filter_kwargs or filter_boundary != "dp" or safe_set != "windowed"):
            raise ValueError("pass either a safety_filter or keyword arguments for one, not both")
        if safety_filter is None:
            base = env.unwrapped
            if not (hasattr(base, "params") and hasattr(base, "task")):
                raise ValueError("SafetyFilter wraps an exotherm CSTR env (it needs env.unwrapped.params and .task)")
            safety_filter = make_safety_filter(base.params, base.task, filter_boundary, safe_set=safe_set,
                                               **filter_kwargs)
        self.safety_filter = safety_filter
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.safety_filter.reset()
        self._obs = np.asarray(obs)
        return obs, info

    def step(self, action: Any):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        a_rl = float(check_action(action)[0])
        a, rec = self.safety_filter.filter(self._obs, a_rl)
        obs, reward, terminated, truncated, info = self.env.step(np.array([a], dtype=np.float64))
        info = dict(info)
        info["filter"] = rec
        self._obs = np.asarray(obs)
        return obs, reward, terminated, truncated, info
