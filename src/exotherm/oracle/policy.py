"""The DP's optimal policy as a controller: the one-step lookahead of :func:`exotherm.oracle.dp.lookahead`.

At (C_A, T, t, flag) the action is the argmax of the same backup the DP made at the grid
points, computed at the state itself: the candidate actions of that state (levels and, in
train mode, its exact crossing actions), their transitions by the environment's step, and
V_{t+1} interpolated at the successors.  Off the grid this is better than reading the
policy table of the nearest point, and on the grid it is the DP's own choice.

Saved and loaded by :mod:`exotherm.rundir.oracle_file`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.oracle.dp import Objective, Solution, lookahead
from exotherm.oracle.grid import StateGrid
from exotherm.task.config import TaskConfig

Array = Any


@dataclass(frozen=True, eq=False)  # identity hash: a jit-static closure over its tables
class DPPolicy:
    """An optimal policy of one objective: ``act(ca, T, t, flag)`` (arrays broadcast, JAX)."""

    grid: StateGrid
    levels: np.ndarray
    model: CSTRParams
    task: TaskConfig
    objective: Objective
    tabs: tuple  # (value, reward, cost) tables (H + 1, 2, n_x) as JAX arrays

    @classmethod
    def from_solution(cls, tables: Any, sol: Solution) -> DPPolicy:
        return cls(grid=tables.grid, levels=tables.levels, model=tables.model, task=tables.task,
                   objective=sol.objective, tabs=tuple(jnp.asarray(x) for x in (sol.value, sol.reward, sol.cost)))

    def evaluate(self, ca: Array, T: Array, t: Array, flag: Array, tabs: tuple | None = None) -> tuple:
        """(action, objective-, reward-, cost-to-go) at true states, steps t and jump flags (flag: jump done)."""
        return lookahead(self, self.tabs if tabs is None else tabs, self.objective, ca, T, t, flag)

    def act(self, ca: Array, T: Array, t: Array, flag: Array, tabs: tuple | None = None) -> Array:
        """Actions in [-1, 1] at true states (n,), steps t (n,) and jump flags (n,)."""
        return self.evaluate(ca, T, t, flag, tabs)[0]
