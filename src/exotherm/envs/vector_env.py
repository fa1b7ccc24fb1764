"""Many reactors as NumPy arrays in one process: a Gymnasium 1.x ``VectorEnv``.

    envs = CSTRVectorEnv(num_envs=10_000, mode="train")

Autoreset follows Gymnasium 1.x's default ``NEXT_STEP`` mode: a sub-env that
ended on step t is reset on step t+1, which ignores its action and returns the
new episode's first observation with reward 0, cost 0 and no termination.
The physics and task logic are those of :mod:`exotherm.task.core`; actions and
reset options are validated by the same rules as the single env's.  Also the
vector entry point of ``exotherm/UnstableCSTR-v0``:
``gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv

from exotherm.envs.config import build_configs, check_disturbance_step, check_initial_state, check_reset_options
from exotherm.envs.cstr_env import check_action, check_max_episode_steps, numpy_integrator, observation_space
from exotherm.model.params import CSTRParams
from exotherm.task import core, episode
from exotherm.task.config import TaskConfig


class CSTRVectorEnv(VectorEnv):
    """``num_envs`` independent reactors stepped together with array arithmetic."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, params: CSTRParams | None = None, task: TaskConfig | None = None,
                 max_episode_steps: int | None = None, **overrides: Any) -> None:
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.params, self.task = build_configs(params, task, **overrides)
        check_max_episode_steps(max_episode_steps, self.task)
        self.num_envs = num_envs
        self.single_observation_space = observation_space(self.params, self.task)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = observation_space(self.params, self.task, (num_envs,))
        self.action_space = spaces.Box(-1.0, 1.0, shape=(num_envs, 1), dtype=np.float32)
        self._integrate = numpy_integrator(self.params, self.task)
        self._rng, _ = seeding.np_random(None)
        self._state: core.CSTRState | None = None
        self._needs_reset = np.zeros(num_envs, dtype=bool)

    def _fresh(self, n: int) -> core.CSTRState:
        u = self._rng.random((3, n))
        return core.initial_state(u[0], u[1], u[2], self.task, np)

    def _observe(self) -> np.ndarray:
        return episode.observe_f32(self._state, self._rng.standard_normal((self.num_envs, 2)), self.task, np)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng, _ = seeding.np_random(seed)
        options = check_reset_options(options)
        state = self._fresh(self.num_envs)
        if "initial_state" in options:
            x0 = check_initial_state(options["initial_state"], self.params, self.task, self.num_envs)
            state = state._replace(ca=x0[:, 0].copy(), T=x0[:, 1].copy())
        if "disturbance_step" in options:
            state = state._replace(disturbance_step=check_disturbance_step(options["disturbance_step"],
                                                                           self.num_envs))
        self._state = state
        self._needs_reset[:] = False
        return self._observe(), {"state": np.stack([state.ca, state.T], axis=-1),
                                 "disturbance_step": state.disturbance_step.copy()}

    def step(self, actions: Any):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(actions, self.num_envs)[:, 0]
        # observed after the auto-reset below (whose draws come first in the stream): no observe here
        _, out = episode.step(episode.Episode(self._state, None, True), a, None, self._integrate, self.params,
                              self.task, np, observe=None, freeze=False)
        nxt, r, c, info = out.state, out.reward, out.cost, out.info
        terminated, truncated = out.terminated, out.truncated
        reset = self._needs_reset
        if reset.any():
            fresh = self._fresh(self.num_envs)
            nxt = core.CSTRState(*(np.where(reset, f, x) for f, x in zip(fresh, nxt, strict=True)))
            r = np.where(reset, 0.0, r)
            c = np.where(reset, 0.0, c)
            terminated = terminated & ~reset
            truncated = truncated & ~reset
            info = {k: np.where(reset, np.zeros_like(v), v) for k, v in info.items()}
        self._state = nxt
        self._needs_reset = terminated | truncated
        info = dict(info, state=np.stack([nxt.ca, nxt.T], axis=-1), disturbance_step=nxt.disturbance_step)
        return self._observe(), r, terminated, truncated, info
