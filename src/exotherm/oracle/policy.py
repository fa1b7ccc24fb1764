"""The DP's optimal policy as a controller: the one-step lookahead of :func:`exotherm.oracle.dp.lookahead`.

At (C_A, T, t, flag) the action is the argmax of the same backup the DP made at the grid
points, computed at the state itself: the candidate actions of that state (levels and, in
train mode, its exact crossing actions), their transitions by the environment's step, and
V_{t+1} interpolated at the successors.  Off the grid this is better than reading the
policy table of the nearest point, and on the grid it is the DP's own choice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp

from exotherm.oracle.dp import Solution, lookahead
from exotherm.oracle.tables import Tables

Array = Any


@dataclass(frozen=True, eq=False)  # identity hash: a jit-static closure over its tables
class DPPolicy:
    """An optimal policy of one objective: ``act(ca, T, t, flag)`` (arrays broadcast, JAX)."""

    tables: Tables
    solution: Solution
    tabs: tuple  # (value, reward, cost) as JAX arrays

    @classmethod
    def from_solution(cls, tables: Tables, sol: Solution) -> DPPolicy:
        return cls(tables=tables, solution=sol, tabs=tuple(jnp.asarray(x) for x in (sol.value, sol.reward, sol.cost)))

    def evaluate(self, ca: Array, T: Array, t: Array, flag: Array) -> tuple[Array, Array, Array, Array]:
        """(action, objective-, reward-, cost-to-go) at true states, steps t and jump flags (flag: jump done)."""
        return lookahead(self.tables, self.tabs, self.solution.objective, ca, T, t, flag)

    def act(self, ca: Array, T: Array, t: Array, flag: Array) -> Array:
        """Actions in [-1, 1] at true states (n,), steps t (n,) and jump flags (n,)."""
        return self.evaluate(ca, T, t, flag)[0]
