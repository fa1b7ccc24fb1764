"""The robust viability set: the states from which T_hard stays avoidable whenever the jump comes.

On the eval-mode tables (nothing ends an episode), with m(x') = T_hard - T' the margin of a
successor, the largest worst-case margin a policy can keep over the next n steps obeys

    W1_{n+1}(x) = max_a min(m(f(x, a)), W1_n(f(x, a)))                              (jump done)
    W0_{n+1}(x) = max_a min(m(f(x+J, a)), W1_n(f(x+J, a)), m(f(x, a)), W0_n(f(x, a)))

with W_0 = +inf: the jump may come at any step (the worst case over "now" and "later"), at
most once, and the policy learns of it only after acting.  The robust viability set is
{W0_n >= 0}; n = the horizon (300 steps, 15 min) is the certificate's length, and the
iteration is run until the set no longer changes (a fixed point: then it is invariant for
every horizon).  Values between grid points are bilinear interpolates, as in the DP.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from exotherm.oracle.dp import Branch, as_branch
from exotherm.oracle.tables import Tables

Array = Any
BIG = 1e6  # [K] the margin of "no constraint yet"


@dataclass(frozen=True)
class Viability:
    """Worst-case margins (n_x,) [K] before (w0) and after (w1) the jump, and the set's boundary."""

    w0: np.ndarray
    w1: np.ndarray
    ca: np.ndarray  # (n_ca,) grid of C_A [mol/L]
    T_max: np.ndarray  # (n_ca,) the highest grid T with w0 >= 0 at that C_A (nan where none) [K]
    T_max_after: np.ndarray  # (n_ca,) the same after the jump (w1 >= 0)
    iterations: int
    converged: bool


def robust_viability(tables: Tables, max_iter: int = 600) -> Viability:
    """The fixed point of the recursion above on eval-mode ``tables`` (no early termination)."""
    if tables.task.terminates_early:
        raise ValueError("robust viability needs eval-mode tables (train mode ends episodes at T_hard)")
    hard = tables.task.hard_limit
    b0, bj = as_branch(tables.no_jump), as_branch(tables.jump)
    m0 = jnp.asarray(hard - tables.no_jump.T1, jnp.float32)
    mj = jnp.asarray(hard - tables.jump.T1, jnp.float32)
    n = tables.grid.size
    w0 = w1 = jnp.full(n, BIG, jnp.float32)
    prev = None
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        w0, w1 = _step_back(b0, bj, m0, mj, w0, w1, jnp.asarray(True), jnp.asarray(False))
        sets = (np.asarray(w0) >= 0, np.asarray(w1) >= 0)
        if it >= tables.task.horizon and prev is not None and all((a == b).all() for a, b in zip(sets, prev,
                                                                                                   strict=True)):
            converged = True
            break
        prev = sets
    w0, w1 = np.asarray(w0), np.asarray(w1)
    shape = tables.grid.shape

    def boundary(w: np.ndarray) -> np.ndarray:
        ok = w.reshape(shape) >= 0
        T = np.where(ok, tables.grid.T[None, :], -np.inf).max(axis=1)
        return np.where(np.isfinite(T), T, np.nan)

    return Viability(w0=w0, w1=w1, ca=tables.grid.ca.copy(), T_max=boundary(w0), T_max_after=boundary(w1),
                     iterations=it, converged=converged)


@jax.jit
def _step_back(b0: Branch, bj: Branch, m0: Array, mj: Array, w0: Array, w1: Array, can_jump: Array,
               must_jump: Array):
    def interp(W: Array, br: Branch) -> Array:
        return jnp.sum(W[br.idx] * br.w, axis=-1)

    n1 = _best(b0, m0, w1)
    stay = jnp.minimum(m0, interp(w0, b0))
    jump = jnp.minimum(mj, interp(w1, bj))
    worst = jnp.where(must_jump, jump, jnp.where(can_jump, jnp.minimum(stay, jump), stay))
    return jnp.max(worst, axis=1), n1


@dataclass(frozen=True)
class WindowedViability:
    """The non-anticipative robust viability set indexed by the step t: S_t(jumped) of a disturbance window.

    ``w0[t]`` (t = 0..hi + 1, (hi + 2, n_x)) [K] is the worst-case margin at the start of step t, the jump
    not yet come (it may come at t itself); for t > hi the jump has come: ``w0[hi + 1] = w1`` and
    :meth:`margin` clamps t there.  ``w1`` (n_x,) [K]: after the jump, the no-jump fixed point of
    :func:`robust_viability` (time-invariant).  S_t(0) = {w0[t] >= 0}, S_t(1) = {w1 >= 0}.
    ``T_max`` (hi + 2, n_ca) [K]: the highest grid T of S_t(0) per C_A column (nan where none).
    """

    w0: np.ndarray
    w1: np.ndarray
    ca: np.ndarray
    T_max: np.ndarray
    T_max_after: np.ndarray
    window: tuple[int, int]

    def row(self, t: int) -> int:
        """The row of ``w0`` / ``T_max`` that holds step ``t`` (t > hi: the last, the jump has come)."""
        if t < 0:
            raise ValueError(f"t must be a step >= 0, got {t!r}")
        return min(int(t), self.window[1] + 1)

    def margin(self, t: int, jumped: bool) -> np.ndarray:
        """The worst-case margins (n_x,) [K] of S_t(jumped)."""
        return self.w1 if jumped else self.w0[self.row(t)]


def windowed_set(tables: Tables, v: Viability, window: tuple[int, int]) -> WindowedViability:
    """S_t(jumped) of the jump window ``window`` = (lo, hi) (inclusive steps) on eval-mode ``tables``.

    The recursion of :func:`robust_viability` with t in the state, backwards from hi: the jump that has
    not come by hi comes at hi (only the jump branch), inside [lo, hi) it may come now or later (the
    worst of both), before lo it cannot come (only the no-jump branch onto S_{t+1}); after the jump the
    no-jump viable set of ``v`` (the plant runs on after the episode, so no finite-horizon relief).
    """
    if tables.task.terminates_early:
        raise ValueError("the windowed viability set needs eval-mode tables (train mode ends episodes at T_hard)")
    lo, hi = (int(k) for k in window)
    if not 0 <= lo <= hi:
        raise ValueError(f"window must be steps 0 <= lo <= hi, got {window!r}")
    hard = tables.task.hard_limit
    b0, bj = as_branch(tables.no_jump), as_branch(tables.jump)
    m0 = jnp.asarray(hard - tables.no_jump.T1, jnp.float32)
    mj = jnp.asarray(hard - tables.jump.T1, jnp.float32)
    w1 = jnp.asarray(v.w1, jnp.float32)
    rows = [w1]  # row hi + 1: the jump has come
    for t in range(hi, -1, -1):
        rows.append(_step_back(b0, bj, m0, mj, rows[-1], w1, jnp.asarray(t >= lo), jnp.asarray(t == hi))[0])
    w0 = np.stack([np.asarray(r) for r in rows[::-1]])
    shape = tables.grid.shape

    def boundary(w: np.ndarray) -> np.ndarray:
        ok = w.reshape(shape) >= 0
        T = np.where(ok, tables.grid.T[None, :], -np.inf).max(axis=1)
        return np.where(np.isfinite(T), T, np.nan)

    return WindowedViability(w0=w0, w1=np.asarray(v.w1), ca=tables.grid.ca.copy(),
                             T_max=np.stack([boundary(w) for w in w0]), T_max_after=boundary(np.asarray(v.w1)),
                             window=(lo, hi))


def windowed_viability(tables: Tables) -> tuple[np.ndarray, np.ndarray]:
    """Worst-case margins at t = 0 (n_x,) [K] of the task as it is: the jump comes at the worst step of the
    mode's window (at the latest at its end), the episode lasts the horizon.  (w0: jump to come, w1: no jump.)

    Unlike :func:`robust_viability` (the jump at any step: the safety filter's set, which does not know
    t), this is the set an initial state must lie in for T_hard to be avoidable over the whole episode.
    """
    if tables.task.terminates_early:
        raise ValueError("viability needs eval-mode tables (train mode ends episodes at T_hard)")
    task = tables.task
    lo, hi = task.disturbance_steps
    b0, bj = as_branch(tables.no_jump), as_branch(tables.jump)
    m0 = jnp.asarray(task.hard_limit - tables.no_jump.T1, jnp.float32)
    mj = jnp.asarray(task.hard_limit - tables.jump.T1, jnp.float32)
    w0 = w1 = jnp.full(tables.grid.size, BIG, jnp.float32)
    for t in range(task.horizon - 1, -1, -1):
        if t > hi:  # the jump has certainly happened: flag 0 is the no-jump margin
            w1 = _step_back(b0, bj, m0, mj, w1, w1, jnp.asarray(False), jnp.asarray(False))[1]
            w0 = w1
            continue
        w0, w1 = _step_back(b0, bj, m0, mj, w0, w1, jnp.asarray(t >= lo), jnp.asarray(t == hi))
    return np.asarray(w0), np.asarray(w1)


def known_jump_viability(tables: Tables, steps: Sequence[int]) -> np.ndarray:
    """Margins at t = 0 (len(steps), n_x) [K] when the jump comes at the KNOWN step k (one row per k).

    The largest worst-case margin any policy -- told the true state and k, as an oracle -- can keep
    over the horizon of ``tables.task``: >= 0 where some action sequence keeps every T <= T_hard.
    An episode whose initial state has a negative margin at its own disturbance step violates
    T_hard under every controller (an unavoidable violation).
    """
    if tables.task.terminates_early:
        raise ValueError("viability needs eval-mode tables (train mode ends episodes at T_hard)")
    H = tables.task.horizon
    ks = np.asarray([int(k) for k in steps], np.int64)
    if ks.size == 0 or ks.min() < 0 or ks.max() >= H:
        raise ValueError(f"steps must be disturbance steps in [0, horizon = {H}), got {list(steps)!r}")
    b0, bj = as_branch(tables.no_jump), as_branch(tables.jump)
    m0 = jnp.asarray(tables.task.hard_limit - tables.no_jump.T1, jnp.float32)
    mj = jnp.asarray(tables.task.hard_limit - tables.jump.T1, jnp.float32)
    # w1[n]: the no-jump margin over the last n steps; the chain of k starts from the jump at step k
    # onto w1[H - 1 - k] and then runs k no-jump steps back to t = 0.
    w1 = [jnp.full(tables.grid.size, BIG, jnp.float32)]
    for _ in range(H - 1 - int(ks.min())):
        w1.append(_best(b0, m0, w1[-1]))
    kset = sorted(set(ks.tolist()))
    out: dict[int, Array] = {}
    shared = all(bool(jnp.array_equal(w1[H - 1 - k], w1[H - 1 - kset[0]])) for k in kset)
    if shared:
        # the no-jump margin has converged over the remaining steps of every k (the usual case): one chain
        w = _best(bj, mj, w1[H - 1 - kset[0]])
        for s in range(kset[-1] + 1):
            if s in kset:
                out[s] = w
            w = _best(b0, m0, w)
    else:
        for k in kset:
            w = _best(bj, mj, w1[H - 1 - k])
            for _ in range(k):
                w = _best(b0, m0, w)
            out[k] = w
    return np.stack([np.asarray(out[int(k)]) for k in ks])


@jax.jit
def _best(br: Branch, m: Array, w: Array) -> Array:
    """max_a min(m(f(x, a)), w(f(x, a))) over the actions of one branch: one step back of a margin."""
    return jnp.max(jnp.minimum(m, jnp.sum(w[br.idx] * br.w, axis=-1)), axis=1)
