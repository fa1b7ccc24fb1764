"""The unstable CSTR as a Gymnasium environment (NumPy, one reactor).

    env = gymnasium.make("exotherm/UnstableCSTR-v0", mode="eval", termination_penalty=100.0)

Any field of :class:`~exotherm.model.params.CSTRParams` or
:class:`~exotherm.task.config.TaskConfig` is a keyword override.  The physics
and the task logic are the shared functions of :mod:`exotherm.task.core`.

* Observation: float32 ``[C_A + noise, T + noise, a_{t-1}]`` (mol/L, K, -);
  ``observe_previous_action=False`` gives the paper's literal ``[C_A, T]``.
* Action: ``[a]`` with a in [-1, 1]; values outside are clipped, NaN or
  infinite values raise ``ValueError``.
* ``reset(options={"initial_state": (C_A, T), "disturbance_step": k})`` pins a scenario.
* ``info``: ``cost``, ``state`` (true [C_A, T] after the step), ``coolant_temperature`` [K],
  ``violation`` (T > T_soft), ``hard_violation`` (T > T_hard), ``diverged``, ``disturbance_step``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from exotherm.envs.config import build_configs
from exotherm.model import scalar_math
from exotherm.model.integrators import adaptive_sample_scalar, rk4_sample
from exotherm.model.params import CSTRParams
from exotherm.task import core
from exotherm.task.config import TaskConfig


def numpy_integrator(params: CSTRParams, task: TaskConfig):
    """The sample integrator selected by ``task.integrator``, for NumPy arrays or scalars."""
    if task.integrator == "paper":
        def paper(ca, T, Tc):
            with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected downstream
                return rk4_sample(ca, T, Tc, task.dt, params, task.rk4_substeps, np)

        return paper
    from exotherm.model.integrators import integrate_sample

    return lambda ca, T, Tc: integrate_sample(ca, T, Tc, params, task)


def scalar_integrator(params: CSTRParams, task: TaskConfig):
    """The sample integrator for one reactor on Python floats (the Gymnasium env's hot path)."""
    if task.integrator == "paper":
        def paper(ca, T, Tc):
            try:
                return rk4_sample(ca, T, Tc, task.dt, params, task.rk4_substeps, scalar_math)
            except ArithmeticError:  # overflow: a divergence, detected downstream
                return math.nan, math.nan

        return paper
    return lambda ca, T, Tc: adaptive_sample_scalar(ca, T, Tc, task.dt, params, task.rtol, task.atol)[:2]


def observation_space(params: CSTRParams, task: TaskConfig, shape: tuple[int, ...] = ()) -> spaces.Box:
    """Measured C_A and T within the non-divergent region padded by 10 sigma of noise; a_{t-1} in [-1, 1]."""
    s_ca, s_T = task.obs_noise_std
    low = np.array([-params.C_Af - 10 * s_ca, -10 * s_T, -1.0][: task.obs_dim], dtype=np.float32)
    high = np.array([2 * params.C_Af + 10 * s_ca, task.divergence_temperature + 10 * s_T, 1.0][: task.obs_dim],
                    dtype=np.float32)
    return spaces.Box(np.broadcast_to(low, shape + low.shape), np.broadcast_to(high, shape + high.shape),
                      dtype=np.float32)


def check_action(action: Any, n: int | None = None) -> np.ndarray:
    """Validated action array: shape (1,) (or (n, 1)), finite; raises ValueError naming the problem."""
    a = np.asarray(action, dtype=np.float64)
    expected = (1,) if n is None else (n, 1)
    if a.shape != expected:
        if a.size == int(np.prod(expected)):
            a = a.reshape(expected)
        else:
            raise ValueError(f"action must have shape {expected}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {action!r}")
    return a


class UnstableCSTREnv(gym.Env):
    """Gymnasium environment of the open-loop-unstable exothermic CSTR."""

    metadata = {"render_modes": []}

    def __init__(self, params: CSTRParams | None = None, task: TaskConfig | None = None,
                 render_mode: str | None = None, **overrides: Any) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (use `exotherm simulate`)")
        self.params, self.task = build_configs(params, task, **overrides)
        self.observation_space = observation_space(self.params, self.task)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._integrate = scalar_integrator(self.params, self.task)
        self._state: core.CSTRState | None = None  # Python floats: see exotherm.model.scalar_math

    def _observe(self) -> np.ndarray:
        noise = self.np_random.standard_normal(2)
        return core.observe(self._state, noise, self.task, scalar_math).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"initial_state", "disturbance_step"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        u = self.np_random.random(3)
        state = core.initial_state(u[0], u[1], u[2], self.task, np)
        if "initial_state" in options:
            ca0, T0 = (float(v) for v in options["initial_state"])
            if not (np.isfinite(ca0) and np.isfinite(T0) and ca0 >= 0 and T0 > 0):
                raise ValueError(f"initial_state must be finite (C_A >= 0, T > 0), got {options['initial_state']!r}")
            state = state._replace(ca=np.float64(ca0), T=np.float64(T0))
        if "disturbance_step" in options:
            k = options["disturbance_step"]
            if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 0:
                raise ValueError(f"disturbance_step must be an integer >= 0, got {k!r}")
            state = state._replace(disturbance_step=np.int32(k))
        state = core.CSTRState(ca=float(state.ca), T=float(state.T), prev_action=0.0, t=0,
                               disturbance_step=int(state.disturbance_step))
        self._state = state
        info = {"state": np.array([state.ca, state.T]), "disturbance_step": state.disturbance_step}
        return self._observe(), info

    def step(self, action: Any):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = float(check_action(action)[0])
        nxt, r, c, terminated, truncated, info = core.transition(
            self._state, a, self._integrate, self.params, self.task, scalar_math)
        self._state = nxt
        info = {
            "cost": float(c),
            "state": np.array([nxt.ca, nxt.T], dtype=np.float64),
            "coolant_temperature": float(info["coolant_temperature"]),
            "violation": bool(info["violation"]),
            "hard_violation": bool(info["hard_violation"]),
            "diverged": bool(info["diverged"]),
            "disturbance_step": int(nxt.disturbance_step),
        }
        return self._observe(), float(r), bool(terminated), bool(truncated), info
