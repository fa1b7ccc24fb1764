"""Backward induction over the episode: the exact optimum of the task on the grid (JAX).

State of the DP: (t, flag, C_A, T) with ``flag`` = the disturbance has happened.  With
``flag = 0`` at step t the jump comes now with the hazard p_t = P(k = t | k >= t) of the
mode's uniform step distribution, and the action is chosen before it is known (as in the
environment: the jump is applied at the start of the step, after the agent acted):

    V_t(x, 1) = max_a  s(x, a) + V_{t+1}(f(x, a), 1)
    V_t(x, 0) = max_a  p_t [s(x+J, a) + V_{t+1}(f(x+J, a), 1)] + (1 - p_t) [s(x, a) + V_{t+1}(f(x, a), 0)]

with s = w_R r - w_C c the objective of one step (eqs. 14, 16 at the next state; no
continuation after a terminating step) and V_H = 0: undiscounted episode sums over the
horizon, the quantities of Tables 4-5.  Alongside the objective the same recursion
evaluates the chosen policy's expected episode reward and cost separately, so every
solution is a point (E[R], E[C]) of the reward-cost plane.

The policy sees the true state and t; its value therefore bounds (up to the grid error)
every policy of the task, including those that act on noisy observations.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import StateGrid, bilinear
from exotherm.oracle.tables import candidates, dp_task, step_from
from exotherm.task.config import TaskConfig

Array = Any
OBJECTIVES = ("cost", "reward", "lagrangian")
# The cost objective maximises -C + COST_TIEBREAK * R: among (near-)cost-optimal actions it takes
# the best for reward.  Its E[C] exceeds the pure minimum by at most COST_TIEBREAK * (R_max - R_min).
COST_TIEBREAK = 1e-6
QUADRATURE_POINTS = 64  # per axis, midpoint rule over the initial-state rectangle


@dataclass(frozen=True)
class Objective:
    """max E[w_reward * R - w_cost * C] (``lam``: the Lagrange multiplier of a lagrangian objective)."""

    name: str
    w_reward: float
    w_cost: float
    lam: float | None = None


def objective(name: str, lam: float | None = None) -> Objective:
    """``cost``: min E[C]; ``reward``: max E[R]; ``lagrangian``: max E[R - lam C] (lam >= 0)."""
    if name not in OBJECTIVES:
        raise ValueError(f"unknown objective {name!r}: choose one of {', '.join(OBJECTIVES)}")
    if name == "cost":
        return Objective(name, COST_TIEBREAK, 1.0)
    if name == "reward":
        return Objective(name, 1.0, 0.0, 0.0)
    if lam is None or isinstance(lam, bool) or not np.isfinite(lam) or lam < 0:
        raise ValueError(f"a lagrangian objective needs a finite multiplier lambda >= 0, got {lam!r}")
    return Objective(name, 1.0, float(lam), float(lam))


def hazards(task: TaskConfig) -> np.ndarray:
    """p_t = P(jump at step t | no jump before t), t = 0..horizon-1 (uniform step window)."""
    lo, hi = task.disturbance_steps
    t = np.arange(task.horizon)
    inside = (t >= lo) & (t <= hi)
    return np.where(inside, 1.0 / np.maximum(hi - t + 1, 1), 0.0).astype(np.float32)


def termination_costs(task: TaskConfig) -> np.ndarray:
    """Cost a terminating step at t adds: termination_cost_rate per step left (core.transition's rule)."""
    t = np.arange(task.horizon)
    return (task.termination_cost_rate * (task.horizon - t - 1)).astype(np.float32)


class Branch(NamedTuple):
    """One action branch of the grid transition: successor indices and weights, its reward, cost, terminal flag."""

    idx: Array
    w: Array
    reward: Array
    cost: Array
    terminal: Array


@dataclass(frozen=True)
class Solution:
    """One objective solved: its values, the policy, and the policy's expected episode reward and cost.

    Tables are (H + 1, 2, n_x) float32 at the grid states, [:, 0] before the jump, [:, 1] after;
    ``expected_*`` average the one-step lookahead at t = 0 (flag 0) over the initial-state
    distribution (see :func:`lookahead`).
    """

    objective: Objective
    value: np.ndarray  # objective-to-go
    reward: np.ndarray  # the policy's expected reward-to-go
    cost: np.ndarray  # the policy's expected cost-to-go
    policy: np.ndarray  # (H, 2, n_x) int16: index of the chosen candidate action
    expected_reward: float
    expected_cost: float
    expected_value: float


def _pick(x: Array, a: Array) -> Array:
    return jnp.take_along_axis(x, a[:, None], axis=1)[:, 0]


def _gather(V: Array, br: Branch) -> Array:
    return jnp.where(br.terminal, 0.0, jnp.sum(V[br.idx] * br.w, axis=-1))


def _gather_at(V: Array, br: Branch, a: Array) -> Array:
    idx = jnp.take_along_axis(br.idx, a[:, None, None], axis=1)[:, 0]
    w = jnp.take_along_axis(br.w, a[:, None, None], axis=1)[:, 0]
    return jnp.where(_pick(br.terminal, a), 0.0, jnp.sum(V[idx] * w, axis=-1))


@jax.jit
def _backward(b0: Branch, bj: Branch, haz: Array, tcost: Array, w_r: Array, w_c: Array):
    def stage(br: Branch, extra: Array) -> tuple[Array, Array]:
        c = br.cost + extra * br.terminal
        return w_r * br.reward - w_c * c, c

    def step(carry, xs):
        V0, V1, R0, R1, C0, C1 = carry
        p, extra = xs
        s0, c0 = stage(b0, extra)
        q1 = s0 + _gather(V1, b0)
        a1 = jnp.argmax(q1, axis=1)
        V1n = _pick(q1, a1)
        R1n = _pick(b0.reward, a1) + _gather_at(R1, b0, a1)
        C1n = _pick(c0, a1) + _gather_at(C1, b0, a1)
        stay = s0 + _gather(V0, b0)

        def before_window(_):
            a0 = jnp.argmax(stay, axis=1)
            return (a0, _pick(stay, a0), _pick(b0.reward, a0) + _gather_at(R0, b0, a0),
                    _pick(c0, a0) + _gather_at(C0, b0, a0))

        def in_window(_):
            sj, cj = stage(bj, extra)
            q0 = p * (sj + _gather(V1, bj)) + (1.0 - p) * stay
            a0 = jnp.argmax(q0, axis=1)
            R = (p * (_pick(bj.reward, a0) + _gather_at(R1, bj, a0))
                 + (1.0 - p) * (_pick(b0.reward, a0) + _gather_at(R0, b0, a0)))
            C = (p * (_pick(cj, a0) + _gather_at(C1, bj, a0))
                 + (1.0 - p) * (_pick(c0, a0) + _gather_at(C0, b0, a0)))
            return a0, _pick(q0, a0), R, C

        a0, V0n, R0n, C0n = jax.lax.cond(p > 0, in_window, before_window, None)
        carry = (V0n, V1n, R0n, R1n, C0n, C1n)
        return carry, (carry, a0.astype(jnp.int16), a1.astype(jnp.int16))

    n = b0.idx.shape[0]
    z = jnp.zeros(n, jnp.float32)
    _, (tabs, a0, a1) = jax.lax.scan(step, (z, z, z, z, z, z), (haz, tcost), reverse=True)
    return tabs, a0, a1


def initial_states(task: TaskConfig, n: int = QUADRATURE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint-rule nodes (n * n,) of the uniform initial-state rectangle (C_A, T)."""
    (lc, hc), (lt, ht) = task.init_CA_range, task.init_T_range
    u = (np.arange(n) + 0.5) / n
    ca, T = np.meshgrid(lc + (hc - lc) * u, lt + (ht - lt) * u, indexing="ij")
    return ca.ravel(), T.ravel()


def as_branch(br: Any) -> Branch:
    return Branch(jnp.asarray(br.idx), jnp.asarray(br.w, jnp.float32), jnp.asarray(br.reward, jnp.float32),
                   jnp.asarray(br.cost, jnp.float32), jnp.asarray(br.terminal))


def _interp(table: Array, row: Array, grid: StateGrid, ca1: Array, T1: Array, terminal: Array) -> Array:
    """Bilinear interpolate of ``table`` (H + 1, 2, n_x) in rows ``row`` (n,) = (t + 1) * 2 + flag at
    successors (n, n_c); 0 after termination."""
    idx, w, _ = bilinear(grid, ca1, T1, jnp)
    flat = table.reshape(-1)[row[:, None, None] * grid.size + idx]
    return jnp.where(terminal, 0.0, jnp.sum(flat * w, axis=-1))


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _lookahead(grid: StateGrid, levels: tuple, model: CSTRParams, task: TaskConfig, w_r: Array, w_c: Array,
               tabs: tuple, ca: Array, T: Array, t: Array, flag: Array) -> tuple:
    step_task = dp_task(task)
    ca, T = ca.astype(jnp.float32), T.astype(jnp.float32)
    t = jnp.clip(t.astype(jnp.int32), 0, task.horizon - 1)
    flag = flag.astype(bool)[:, None]
    a = candidates(ca, T, np.asarray(levels), model, step_task)  # (n, n_c)
    p = jnp.asarray(hazards(task))[t][:, None]
    extra = jnp.asarray(termination_costs(task))[t][:, None]

    def branch(jump: bool, f: int) -> tuple[Array, Array, Array]:
        ca1, T1, r, c, term = step_from(ca[:, None], T[:, None], a, jump, model, step_task)
        c = c + extra * term
        V, R, C = (_interp(x, (t + 1) * 2 + f, grid, ca1, T1, term) for x in tabs)
        return w_r * r - w_c * c + V, r + R, c + C

    done = branch(False, 1)
    jumped, stay = branch(True, 1), branch(False, 0)
    q = [jnp.where(flag, d, p * j + (1.0 - p) * s) for d, j, s in zip(done, jumped, stay, strict=True)]
    best = jnp.argmax(q[0], axis=1)[:, None]
    pick = [jnp.take_along_axis(x, best, axis=1)[:, 0] for x in (a, *q)]
    return tuple(pick)


def lookahead(spec: Any, sol_tabs: tuple, obj: Objective, ca: Array, T: Array, t: Array, flag: Array) -> tuple:
    """Greedy action, objective-, reward- and cost-to-go at true states (n,), steps t and jump flags.

    The DP's backup computed at the states themselves (their own candidate actions and exact
    transitions, V_{t+1} interpolated at the successors).  ``sol_tabs`` = (value, reward, cost)
    tables as JAX arrays; ``spec`` holds ``grid``, ``levels``, ``model`` and ``task`` (the
    :class:`~exotherm.oracle.tables.Tables` or a loaded policy).
    """
    args = (jnp.atleast_1d(jnp.asarray(x)) for x in (ca, T, t, flag))
    return _lookahead(spec.grid, tuple(float(x) for x in spec.levels), spec.model, spec.task,
                      jnp.float32(obj.w_reward), jnp.float32(obj.w_cost), sol_tabs, *args)


def solve(tables: Any, task: TaskConfig, obj: Objective) -> Solution:
    """Backward induction on ``tables`` (grid, no_jump, jump branches) for ``obj``."""
    if obj.w_reward < 0 or obj.w_cost < 0:
        raise ValueError(f"objective weights must be >= 0, got {obj}")
    b0, bj = as_branch(tables.no_jump), as_branch(tables.jump)
    tabs, a0, a1 = _backward(b0, bj, jnp.asarray(hazards(task)), jnp.asarray(termination_costs(task)),
                             jnp.float32(obj.w_reward), jnp.float32(obj.w_cost))
    full = []
    for f0, f1 in ((tabs[0], tabs[1]), (tabs[2], tabs[3]), (tabs[4], tabs[5])):
        x = np.zeros((task.horizon + 1, 2, tables.grid.size), np.float32)
        x[:-1, 0], x[:-1, 1] = np.asarray(f0), np.asarray(f1)
        full.append(x)
    policy = np.stack([np.asarray(a0), np.asarray(a1)], axis=1)
    ca0, T0 = initial_states(task)
    z = np.zeros(ca0.size, np.int32)
    _, ev, er, ec = (np.asarray(x) for x in lookahead(tables, tuple(jnp.asarray(x) for x in full), obj,
                                                      ca0, T0, z, z))
    return Solution(objective=obj, value=full[0], reward=full[1], cost=full[2], policy=policy,
                    expected_reward=float(er.mean()), expected_cost=float(ec.mean()), expected_value=float(ev.mean()))
