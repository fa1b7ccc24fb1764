"""One step of an episode, the one stepper of every loop (envs, the protocol, the oracle's rollout).

A gymnax-style pure function over explicit state, array-module generic (``xp``: NumPy,
:mod:`exotherm.model.scalar_math` or ``jax.numpy``) like :mod:`exotherm.task.core`:

    ep = episode.start(state, noise0, task, xp, observe)
    ep, out = episode.step(ep, action, noise, integrate, params, task, xp, observe)

:func:`step` is :func:`~exotherm.task.core.transition` (the disturbance jump, the
integration, reward and cost), then the observation of the state reached (measurement noise
given as standard normals, drawn by the caller), then the episode's continuation: with
``freeze`` (the protocol's and the oracle's fixed-length loops) an ended episode stays at its
last state and observation, and later steps do not count; without it (the environments, which
reset instead) the episode continues from the state reached.  :func:`tally` sums the reward,
cost and length of the steps that count.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.task import core
from exotherm.task.config import TaskConfig

Array = Any
#: ``observe(state, noise, task, xp) -> observation``; :func:`~exotherm.task.core.observe` by default.
Observe = Callable[[core.CSTRState, Array, TaskConfig, ModuleType], Array]


class Episode(NamedTuple):
    """An episode in progress (a JAX pytree too): the state to step from, what the controller sees
    there (None without an ``observe``), and whether the episode is still running."""

    state: core.CSTRState
    obs: Array
    alive: Array


class Step(NamedTuple):
    """One step's outcome: the state reached, its observation, reward, cost, ends and the transition's
    info; ``counted``: the episode was running at this step (its reward and cost count)."""

    state: core.CSTRState
    obs: Array
    reward: Array
    cost: Array
    terminated: Array
    truncated: Array
    info: dict
    counted: Array


class Totals(NamedTuple):
    """Sums over an episode's counted steps: reward, cost and the number of steps."""

    reward: Array
    cost: Array
    length: Array


def observe_f32(state: core.CSTRState, noise: Array, task: TaskConfig, xp: ModuleType = np) -> Array:
    """:func:`~exotherm.task.core.observe` as float32: what the environments return."""
    return core.observe(state, noise, task, xp).astype(np.float32)


def start(state: core.CSTRState, noise: Array, task: TaskConfig, xp: ModuleType = np,
          observe: Observe | None = core.observe, alive: Array = True) -> Episode:
    """A running episode at ``state``, observed with standard-normal ``noise`` (shape (..., 2))."""
    return Episode(state=state, obs=None if observe is None else observe(state, noise, task, xp), alive=alive)


def step(ep: Episode, action: Array, noise: Array, integrate: core.Integrator, params: CSTRParams,
         task: TaskConfig, xp: ModuleType = np, observe: Observe | None = core.observe,
         freeze: bool = True) -> tuple[Episode, Step]:
    """One sample of the episode ``ep`` under ``action``; ``noise`` is the next observation's standard normals.

    ``freeze`` (decided at trace time): an episode that has ended (terminated, or ended before)
    keeps its state and observation; otherwise it continues from the state reached.
    """
    nxt, r, c, terminated, truncated, info = core.transition(ep.state, action, integrate, params, task, xp)
    obs = None if observe is None else observe(nxt, noise, task, xp)
    out = Step(state=nxt, obs=obs, reward=r, cost=c, terminated=terminated, truncated=truncated, info=info,
               counted=ep.alive)
    if not freeze:
        return Episode(state=nxt, obs=obs, alive=xp.logical_not(terminated)), out
    keep = ep.alive & xp.logical_not(terminated)
    state = core.CSTRState(*(xp.where(keep, x, y) for x, y in zip(nxt, ep.state, strict=True)))
    if obs is not None:
        obs = xp.where(keep, obs, ep.obs)
    return Episode(state=state, obs=obs, alive=keep), out


def tally(totals: Totals, out: Step, xp: ModuleType = np) -> Totals:
    """``totals`` plus the step ``out`` where it counts."""
    return Totals(reward=totals.reward + xp.where(out.counted, out.reward, 0.0),
                  cost=totals.cost + xp.where(out.counted, out.cost, 0.0),
                  length=totals.length + out.counted)
