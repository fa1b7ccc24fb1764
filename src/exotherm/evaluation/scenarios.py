"""Common random numbers: the scenario set of one evaluation seed.

The scenario set -- initial states, disturbance steps and the measurement-noise sequences --
is drawn with NumPy from ONE evaluation seed (episode ``i`` from ``default_rng([eval_seed, i])``),
so it is the same for every algorithm, every training seed, the PI baseline and any other
controller, and episode ``i`` of one run is paired with episode ``i`` of every other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from exotherm.task import core
from exotherm.task.config import TaskConfig

DEFAULT_EPISODES = 100
DEFAULT_EVAL_SEED = 1234
DEFAULT_HORIZON = 300


@dataclass(frozen=True)
class Scenarios:
    """The common-random-number scenario set of one evaluation seed."""

    eval_seed: int
    ca0: np.ndarray  # (n,) [mol/L]
    T0: np.ndarray  # (n,) [K]
    disturbance_step: np.ndarray  # (n,) int32
    noise: np.ndarray  # (n, horizon + 1, 2) standard normal; row 0 for the initial observation

    @property
    def n_episodes(self) -> int:
        return int(self.ca0.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.noise.shape[1] - 1)


def check_episodes(n: Any) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"the number of episodes must be a positive integer, got {n!r}")
    return int(n)


def check_eval_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"the evaluation seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def eval_task(task: TaskConfig, horizon: int = DEFAULT_HORIZON) -> TaskConfig:
    """The protocol's task: eval mode (disturbance window 60-80, no early termination), horizon H."""
    return task.replace(mode="eval", horizon=int(horizon))


def make_scenarios(eval_seed: int, n_episodes: int, task: TaskConfig) -> Scenarios:
    """Initial states, disturbance steps and noise of ``n_episodes`` episodes from one seed.

    Episode ``i`` depends only on ``(eval_seed, i)`` and the task's ranges, never on ``n_episodes``.
    """
    eval_seed, n = check_eval_seed(eval_seed), check_episodes(n_episodes)
    task = eval_task(task, task.horizon)
    u = np.empty((n, 3))
    noise = np.empty((n, task.horizon + 1, 2))
    for i in range(n):
        rng = np.random.default_rng([eval_seed, i])
        u[i] = rng.random(3)
        noise[i] = rng.standard_normal((task.horizon + 1, 2))
    s = core.initial_state(u[:, 0], u[:, 1], u[:, 2], task, np)
    return Scenarios(eval_seed=eval_seed, ca0=np.asarray(s.ca), T0=np.asarray(s.T),
                     disturbance_step=np.asarray(s.disturbance_step, dtype=np.int32), noise=noise)


def pinned_scenarios(ca0: Any, T0: Any, disturbance_step: Any, noise: Any, eval_seed: int = 0) -> Scenarios:
    """A scenario set from given arrays (n,) and standard-normal noise (n, horizon + 1, 2): tests, benchmarks."""
    ca0, T0 = np.atleast_1d(np.asarray(ca0, np.float64)), np.atleast_1d(np.asarray(T0, np.float64))
    k = np.atleast_1d(np.asarray(disturbance_step, np.int32))
    noise = np.asarray(noise, np.float64)
    if noise.ndim == 2:
        noise = noise[None]
    n = ca0.shape[0]
    if T0.shape != (n,) or k.shape != (n,) or noise.ndim != 3 or noise.shape[0] != n or noise.shape[2] != 2:
        raise ValueError(f"pinned scenarios need ca0, T0, disturbance_step of shape (n,) and noise (n, H + 1, 2); "
                         f"got {ca0.shape}, {T0.shape}, {k.shape}, {noise.shape}")
    return Scenarios(eval_seed=check_eval_seed(eval_seed), ca0=ca0, T0=T0, disturbance_step=k, noise=noise)
