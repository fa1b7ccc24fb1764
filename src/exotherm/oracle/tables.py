"""Transitions of the CSTR task from every grid state under every candidate action (JAX).

The step is the environment's own: :func:`exotherm.task.core.transition` with the JAX
driver of the environment's integrator (:func:`exotherm.envs.jax_env.make_integrator`),
so the DP and the environment cannot disagree about the model.  Two branches per
(state, action): no jump, and the +``disturbance_magnitude`` K jump applied at the start
of the step (the disturbance of that step).

Candidate actions are ``Resolution.n_actions`` uniform levels and, in train mode, the
exact *crossing* actions of the state and of its jumped twin: the smallest action whose
next temperature exceeds T_hard + CROSSING_MARGIN (found by bisection; T_next increases
with the action).
Among the actions that end a train episode, this one has the highest reward and the
lowest cost (both depend on T_next only, and get worse as it rises), so the step that
lets the reactor cross T_hard is never limited by the action grid.

The smoothness term (eq. 15) is left out of the DP (it needs a_{t-1} as a third state):
its largest possible total, ``weight_smooth * 4 * (horizon - 1)``, bounds the error that
this makes in any episode reward, and the evaluated DP policies pay it as every policy does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from exotherm.envs.jax_env import EnvParams, make_integrator
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import (
    DEFAULT_RESOLUTION,
    Resolution,
    StateGrid,
    action_levels,
    bilinear,
    make_grid,
    reachable,
    table_bytes,
)
from exotherm.task import core
from exotherm.task.config import TaskConfig

Array = Any
BISECTION_STEPS = 18  # action resolution 2 / 2**18 ~ 8e-6: T_next within ~4e-4 K of the target (slope <~ 50 K)
# The crossing action aims at T_next > T_hard + CROSSING_MARGIN, not T_hard + 0: a target within
# the float32 integrator's error (~7e-4 K at 400 K) could stop at T_hard in the float64 env and
# not end the episode.  The margin costs 0.2 * ((15.01)^2 - 15^2) = 0.06 cost units.
CROSSING_MARGIN = 0.01  # [K]
CHUNK = 4096  # grid states per compiled batch


def dp_task(task: TaskConfig) -> TaskConfig:
    """The task the one-step tables are built with: the termination cost is added per t by the DP."""
    return task.replace(termination_cost_rate=0.0)


def step_from(ca: Array, T: Array, a: Array, jump: bool, model: CSTRParams, task: TaskConfig) -> tuple:
    """One environment step from (ca, T) under ``a``, with or without the jump, no smoothness term.

    Returns (ca', T', reward, cost, terminated).  Arrays broadcast; JAX.
    """
    integrate = make_integrator(EnvParams(model=model, task=task))
    ca, T, a = jnp.broadcast_arrays(*(jnp.asarray(x, jnp.float32) for x in (ca, T, a)))
    zero = jnp.zeros(ca.shape, jnp.int32)
    state = core.CSTRState(ca=ca, T=T, prev_action=a, t=zero, disturbance_step=zero if jump else zero - 1)
    nxt, r, c, terminated, _, _ = core.transition(state, a, integrate, model, task, jnp)
    return nxt.ca, nxt.T, r, c, terminated


def crossing_action(ca: Array, T: Array, jump: bool, model: CSTRParams, task: TaskConfig) -> Array:
    """The smallest action in [-1, 1] whose next T exceeds T_hard + margin (-1 if all do, +1 if none does)."""

    def T_next(a: Array) -> Array:
        return step_from(ca, T, a, jump, model, task)[1]

    lo = jnp.full(jnp.shape(ca), -1.0, jnp.float32)
    hi = jnp.ones_like(lo)
    target = task.hard_limit + CROSSING_MARGIN
    all_cross = T_next(lo) > target
    none_cross = T_next(hi) <= target

    def body(_: int, bounds: tuple[Array, Array]) -> tuple[Array, Array]:
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        cross = T_next(mid) > target
        return jnp.where(cross, lo, mid), jnp.where(cross, mid, hi)

    _, hi_b = jax.lax.fori_loop(0, BISECTION_STEPS, body, (lo, hi))
    return jnp.where(all_cross, -1.0, jnp.where(none_cross, 1.0, hi_b))


def candidates(ca: Array, T: Array, levels: Array, model: CSTRParams, task: TaskConfig) -> Array:
    """Candidate actions (n, n_c) of states (n,): the levels, and in train mode the two crossing actions."""
    n = jnp.shape(ca)[0]
    grid = jnp.broadcast_to(jnp.asarray(levels, jnp.float32), (n, len(levels)))
    if not task.terminates_early:
        return grid
    extra = [crossing_action(ca, T, jump, model, task) for jump in (False, True)]
    return jnp.concatenate([grid, jnp.stack(extra, axis=-1)], axis=-1)


def n_candidates(res: Resolution, task: TaskConfig) -> int:
    return res.n_actions + (2 if task.terminates_early else 0)


@dataclass(frozen=True)
class Branch:
    """Every (state, candidate) transition of one branch (no jump / jump), as NumPy arrays."""

    idx: np.ndarray  # (n_x, n_c, 4) int32: corners of the next state
    w: np.ndarray  # (n_x, n_c, 4) float32: their bilinear weights
    reward: np.ndarray  # (n_x, n_c) eq. 14 at the next state (minus the termination penalty)
    cost: np.ndarray  # (n_x, n_c) eq. 16 at the next state
    terminal: np.ndarray  # (n_x, n_c) bool: the step ends the episode (train: T' > T_hard)
    ca1: np.ndarray  # (n_x, n_c) next C_A [mol/L]
    T1: np.ndarray  # (n_x, n_c) next T [K]
    outside: float  # largest distance (grid cells) a reachable state's non-terminal successor lies outside


@dataclass(frozen=True)
class Tables:
    """The one-step model of the task on a grid: candidate actions and both branches."""

    grid: StateGrid
    levels: np.ndarray  # (n_a,) uniform action levels
    actions: np.ndarray  # (n_x, n_c) candidate actions of every grid state
    no_jump: Branch
    jump: Branch
    task: TaskConfig
    model: CSTRParams


def _chunk(ca: Array, T: Array, inside: Array, levels: Array, model: CSTRParams, task: TaskConfig,
           grid: StateGrid) -> tuple:
    a = candidates(ca, T, levels, model, task)
    out = [a]
    for jump in (False, True):
        ca1, T1, r, c, term = step_from(ca[:, None], T[:, None], a, jump, model, task)
        idx, w, outside = bilinear(grid, ca1, T1, jnp)
        off = jnp.where(term | ~inside[:, None], 0.0, outside)
        out += [idx, w.astype(jnp.float32), r, c, term, ca1, T1, jnp.max(off)]
    return tuple(out)


def check_memory(grid: StateGrid, n_c: int, horizon: int, limit_bytes: int | None = None) -> int:
    """Bytes the DP needs; a ValueError with the estimate where it exceeds ``limit_bytes``."""
    need = table_bytes(grid, n_c, horizon)
    if limit_bytes is None:
        limit_bytes = int(0.6 * _available_bytes())
    if need > limit_bytes:
        raise ValueError(f"the DP grid {grid.shape[0]} x {grid.shape[1]} states x {n_c} actions needs about "
                         f"{need / 2**30:.1f} GiB, more than the {limit_bytes / 2**30:.1f} GiB allowed: "
                         "choose a coarser resolution")
    return need


def _available_bytes() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 8 * 2**30


def build_tables(model: CSTRParams, task: TaskConfig, res: Resolution = DEFAULT_RESOLUTION,
                 progress: Any = None) -> Tables:
    """Transitions of every grid state under every candidate action, both branches.

    ``progress``: an optional callable(done, total) called after each chunk.
    """
    grid = make_grid(model, task, res)
    levels = action_levels(res)
    step_task = dp_task(task)
    check_memory(grid, n_candidates(res, task), task.horizon)
    ca, T = (x.astype(np.float32) for x in grid.points())
    inside_all = reachable(grid, model, task)
    fn = jax.jit(lambda c, t, m: _chunk(c, t, m, levels, model, step_task, grid))
    parts = []
    for start in range(0, grid.size, CHUNK):
        sl = slice(start, min(start + CHUNK, grid.size))
        m = sl.stop - sl.start
        c, t, inside = np.zeros(CHUNK, np.float32), np.full(CHUNK, grid.T[0], np.float32), np.zeros(CHUNK, bool)
        c[:m], t[:m], inside[:m] = ca[sl], T[sl], inside_all[sl]  # padded: one compiled shape
        parts.append([np.asarray(x)[:m] if np.ndim(x) else float(x) for x in fn(c, t, inside)])
        if progress is not None:
            progress(sl.stop, grid.size)
    cols = list(zip(*parts, strict=True))
    actions = np.concatenate(cols[0])

    def branch(k: int) -> Branch:
        idx, w, r, c, term, ca1, T1 = (np.concatenate(cols[k + i]) for i in range(7))
        return Branch(idx=idx, w=w, reward=r, cost=c, terminal=term, ca1=ca1, T1=T1,
                      outside=float(max(cols[k + 7])))

    return Tables(grid=grid, levels=levels, actions=actions, no_jump=branch(1), jump=branch(9),
                  task=task, model=model)


__all__ = ["Branch", "Tables", "build_tables", "candidates", "check_memory", "crossing_action", "n_candidates",
           "step_from"]
