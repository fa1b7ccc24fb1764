"""The unstable CSTR as a Gymnasium environment (NumPy, one reactor).

    env = gymnasium.make("exotherm/UnstableCSTR-v0", mode="eval", termination_penalty=100.0)

Any field of :class:`~exotherm.model.params.CSTRParams` or
:class:`~exotherm.task.config.TaskConfig` is a keyword override.  The physics
and the task logic are the shared functions of :mod:`exotherm.task.core`.

* Observation: float32 ``[C_A + noise, T + noise, a_{t-1}]`` (mol/L, K, -);
  ``observe_previous_action=False`` gives the paper's literal ``[C_A, T]``;
  ``observe_time=True`` (beyond the paper) appends the clock ``t / horizon`` as the last entry.
* Action: ``[a]`` (shape (1,), real numbers) with a in [-1, 1]; values outside are
  clipped; NaN or infinite values, strings, bools and other shapes raise ``ValueError``.
* Episodes end at ``horizon`` steps (``truncated=True``): the registration has no
  ``max_episode_steps``, so ``gym.make(..., horizon=500)`` gives 500-step episodes.
  An explicit ``gym.make(..., max_episode_steps=N)`` adds Gymnasium's TimeLimit on
  top (episodes then end at min(N, horizon)); ``gym.make_vec(..., max_episode_steps=N)``
  with N other than the horizon is an error.
* ``render_mode="rgb_array"``: ``render()`` returns a small image of T over the episode.
* ``reset(options={"initial_state": (C_A, T), "disturbance_step": k})`` pins a scenario.
* ``info``: ``cost``, ``state`` (true [C_A, T] after the step), ``coolant_temperature`` [K],
  ``violation`` (T > T_soft), ``hard_violation`` (T > T_hard), ``diverged``, ``disturbance_step``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from exotherm.envs.config import build_configs, check_disturbance_step, check_initial_state, check_reset_options
from exotherm.model import integrators, scalar_math
from exotherm.model.params import CSTRParams
from exotherm.task import core, episode
from exotherm.task.config import TaskConfig


def numpy_integrator(params: CSTRParams, task: TaskConfig):
    """The sample integrator the task selects, for NumPy arrays or scalars."""
    return integrators.make(task.integrator_spec, params, task.dt, "numpy")


def scalar_integrator(params: CSTRParams, task: TaskConfig):
    """The sample integrator for one reactor on Python floats (the Gymnasium env's hot path)."""
    return integrators.make(task.integrator_spec, params, task.dt, "scalar")


def observation_space(params: CSTRParams, task: TaskConfig, shape: tuple[int, ...] = ()) -> spaces.Box:
    """Measured C_A and T within the non-divergent region padded by 10 sigma of noise; a_{t-1} in [-1, 1];
    the clock t / horizon in [0, 1]."""
    s_ca, s_T = task.obs_noise_std
    low = [-params.C_Af - 10 * s_ca, -10 * s_T]
    high = [2 * params.C_Af + 10 * s_ca, task.divergence_temperature + 10 * s_T]
    if task.observe_previous_action:
        low, high = low + [-1.0], high + [1.0]
    if task.observe_time:
        low, high = low + [0.0], high + [1.0]
    low, high = np.array(low, dtype=np.float32), np.array(high, dtype=np.float32)
    return spaces.Box(np.broadcast_to(low, shape + low.shape), np.broadcast_to(high, shape + high.shape),
                      dtype=np.float32)


def check_action(action: Any, n: int | None = None) -> np.ndarray:
    """Validated action array as float64: shape (1,) (or (n, 1)), real numbers, finite.

    Rejects what the action space (a Box) rejects for type or shape: strings, bools,
    complex or object arrays, scalars and other shapes; values outside [-1, 1] are
    clipped later.  Raises ValueError naming the problem.
    """
    expected = (1,) if n is None else (n, 1)
    try:
        a = np.asarray(action)
    except (ValueError, TypeError):  # ragged sequences
        raise ValueError(f"action must be a real array of shape {expected}, got {action!r}") from None
    if a.dtype.kind not in "iuf":
        raise ValueError(f"action must be a real array of shape {expected}, got {a.dtype} value {action!r}")
    if a.shape != expected:
        raise ValueError(f"action must have shape {expected}, got shape {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {action!r}")
    return a


def check_max_episode_steps(max_episode_steps: int | None, task: TaskConfig) -> None:
    """A TimeLimit length that disagrees with the task's horizon is an error (the horizon rules)."""
    if max_episode_steps is not None and max_episode_steps != task.horizon:
        raise ValueError(
            f"max_episode_steps={max_episode_steps} differs from the task's horizon={task.horizon}: "
            f"episodes end at the horizon (truncated=True); pass horizon={max_episode_steps} instead")


def render_rgb(T_history: list[float], params: CSTRParams, task: TaskConfig,
               height: int = 96, width: int = 160) -> np.ndarray:
    """A small RGB image (uint8, height x width x 3) of the episode's reactor temperature.

    White background, the setpoint in grey, T_soft in orange, T_hard in magenta, T(t)
    in blue; time runs left to right over the horizon, T over [T_sp - 60, T_hard + 20] K.
    """
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    lo, hi = task.setpoint_T - 60.0, task.hard_limit + 20.0

    def row(T):
        frac = (np.clip(np.asarray(T, dtype=np.float64), lo, hi) - lo) / (hi - lo)
        return (height - 1 - np.round(frac * (height - 1))).astype(int)

    for T, colour in ((task.setpoint_T, (150, 150, 150)), (task.soft_limit, (255, 140, 0)),
                      (task.hard_limit, (200, 0, 200))):
        img[row(T), :] = colour
    if T_history:
        cols = np.round(np.arange(len(T_history)) * (width - 1) / max(task.horizon, 1)).astype(int)
        keep = cols < width
        img[row(np.asarray(T_history)[keep]), cols[keep]] = (0, 60, 200)
    return img


class UnstableCSTREnv(gym.Env):
    """Gymnasium environment of the open-loop-unstable exothermic CSTR."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, params: CSTRParams | None = None, task: TaskConfig | None = None,
                 render_mode: str | None = None, **overrides: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; supported: "
                             f"{self.metadata['render_modes']} or None (figures: `exotherm simulate`)")
        self.render_mode = render_mode
        self.params, self.task = build_configs(params, task, **overrides)
        self._T_history: list[float] = []
        self.observation_space = observation_space(self.params, self.task)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._integrate = scalar_integrator(self.params, self.task)
        self._state: core.CSTRState | None = None  # Python floats: see exotherm.model.scalar_math

    def _observe(self) -> np.ndarray:
        return episode.observe_f32(self._state, self.np_random.standard_normal(2), self.task, scalar_math)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = check_reset_options(options)
        u = self.np_random.random(3)
        state = core.initial_state(u[0], u[1], u[2], self.task, np)
        if "initial_state" in options:
            ca0, T0 = check_initial_state(options["initial_state"], self.params, self.task)
            state = state._replace(ca=ca0, T=T0)
        if "disturbance_step" in options:
            state = state._replace(disturbance_step=check_disturbance_step(options["disturbance_step"]))
        state = core.CSTRState(ca=float(state.ca), T=float(state.T), prev_action=0.0, t=0,
                               disturbance_step=int(state.disturbance_step))
        self._state = state
        self._T_history = [state.T]
        info = {"state": np.array([state.ca, state.T]), "disturbance_step": state.disturbance_step}
        return self._observe(), info

    def render(self) -> np.ndarray | None:
        """``render_mode="rgb_array"``: a small image of T over the episode (see :func:`render_rgb`)."""
        if self.render_mode is None:
            return None
        return render_rgb(self._T_history, self.params, self.task)

    def step(self, action: Any):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = float(check_action(action)[0])
        noise = self.np_random.standard_normal(2)  # the transition draws nothing: the same stream as after it
        _, out = episode.step(episode.Episode(self._state, None, True), a, noise, self._integrate, self.params,
                              self.task, scalar_math, episode.observe_f32, freeze=False)
        self._state = nxt = out.state
        info = out.info
        if self.render_mode is not None:
            self._T_history.append(nxt.T)
        info = {
            "cost": float(out.cost),
            "state": np.array([nxt.ca, nxt.T], dtype=np.float64),
            "coolant_temperature": float(info["coolant_temperature"]),
            "violation": bool(info["violation"]),
            "hard_violation": bool(info["hard_violation"]),
            "diverged": bool(info["diverged"]),
            "disturbance_step": int(nxt.disturbance_step),
        }
        return out.obs, float(out.reward), bool(out.terminated), bool(out.truncated), info
