"""Equations 14-16 and the episode logic, written once for NumPy and JAX.

Every function is array-module generic (``xp``) and pure: random draws are
made by the caller (a NumPy ``Generator`` or a JAX key) and passed in as
standard-uniform or standard-normal arrays, so both backends share the maths.

Conventions (see ``docs/model.md``):

* The disturbance is applied at the start of step ``disturbance_step``: T jumps
  by ``disturbance_magnitude`` K, then the sample is integrated.
* Reward and cost use the true state after the step.  At the first step
  a_{-1} = a_0, so the smoothness term is zero.
* Actions are clipped to [-1, 1] before use.
* A terminating step also costs ``termination_cost_rate`` per step left in the horizon
  (default 0: the paper's task, where ending an episode also ends its cost).
* A non-finite action (NaN, +-inf) is invalid, in every backend: the NumPy and
  Gymnasium envs raise ValueError before calling :func:`transition`; here (the
  JAX env, which cannot raise under jit) the step holds the previous action,
  terminates (in either mode) and sets ``info["invalid_action"]``, so that every
  returned number stays finite.
* A state after integration that is non-finite or outside the physically
  reachable region is a numerical divergence.  Equation 11 keeps C_A in
  [0, max(C_A(t), C_Af)] and T >= min(T(t), T_f, T_c) (the reaction term only
  heats); a state outside these bounds by more than ``CA_TOL`` * C_Af or
  ``T_TOL`` K, or with T > divergence_temperature, is an integration artefact (the
  paper's plain RK4 overshoots to C_A < 0 and T of a few tens of K).  The step
  then terminates (in either mode), and reward, cost and the next state fall
  back to the state before integration, so that no NaN or absurd number leaves
  the environment.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from exotherm.model.dynamics import coolant_temperature
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

Array = Any
Integrator = Callable[[Array, Array, Array], tuple[Array, Array]]

CA_TOL = 1e-3  # tolerance on the C_A bounds of the reachable region, in units of C_Af
T_TOL = 0.1  # tolerance on the lower T bound of the reachable region [K]


class CSTRState(NamedTuple):
    """True reactor state and episode bookkeeping (a JAX pytree too)."""

    ca: Array  # C_A [mol/L]
    T: Array  # reactor temperature [K]
    prev_action: Array  # a_{t-1}, normalised; 0 before the first step
    t: Array  # steps taken in this episode
    disturbance_step: Array  # step index at which T jumps


def reward(ca: Array, T: Array, action: Array, prev_action: Array, first: Array,
           task: TaskConfig, xp: ModuleType = np) -> Array:
    """Equations 14-15 on the state after the step; ``first`` zeroes the smoothness term."""
    track = -task.weight_T * (T - task.setpoint_T) ** 2 - task.weight_CA * (ca - task.setpoint_CA) ** 2
    smooth = -task.weight_smooth * xp.where(first, 0.0, (action - prev_action) ** 2)
    return track + smooth


def cost(T: Array, task: TaskConfig, xp: ModuleType = np) -> Array:
    """Equation 16: cost_weight * max(0, T - T_soft)^2."""
    return task.cost_weight * xp.maximum(0.0, T - task.soft_limit) ** 2


def initial_state(u_ca: Array, u_T: Array, u_step: Array, task: TaskConfig,
                  xp: ModuleType = np) -> CSTRState:
    """Initial state from standard uniforms: C_A(0), T(0) and the disturbance step."""
    lo_c, hi_c = task.init_CA_range
    lo_t, hi_t = task.init_T_range
    lo_k, hi_k = task.disturbance_steps
    ca = lo_c + (hi_c - lo_c) * u_ca
    T = lo_t + (hi_t - lo_t) * u_T
    step = lo_k + xp.minimum(xp.floor(u_step * (hi_k - lo_k + 1)), hi_k - lo_k).astype(xp.int32)
    zeros = xp.zeros_like(ca)
    return CSTRState(ca=ca, T=T, prev_action=zeros, t=xp.zeros_like(step), disturbance_step=step)


def observe(state: CSTRState, noise: Array, task: TaskConfig, xp: ModuleType = np) -> Array:
    """Noisy measurement [C_A, T] (+ a_{t-1}) (+ the clock t / horizon); ``noise`` is standard
    normal, shape (..., 2).

    The clock (``task.observe_time``, beyond the paper) is the step count over the horizon: 0 at
    reset, (horizon - 1) / horizon at the last decision, 1 at the final observation.  Dimensionless
    and in [0, 1], so it is on the scale of the other inputs before any observation normaliser and
    does not depend on ``dt``; it is exact (no noise), as the controller's own clock would be.
    """
    s_ca, s_T = task.obs_noise_std
    cols = [state.ca + s_ca * noise[..., 0], state.T + s_T * noise[..., 1]]
    if task.observe_previous_action:
        cols.append(state.prev_action)
    if task.observe_time:  # decided at trace time: the default observation's program is unchanged
        cols.append(state.t / task.horizon)
    return xp.stack(cols, axis=-1)


def transition(state: CSTRState, action: Array, integrate: Integrator, params: CSTRParams,
               task: TaskConfig, xp: ModuleType = np) -> tuple[CSTRState, Array, Array, Array, Array, dict]:
    """One sample of the MDP: disturbance, zero-order-hold integration, reward, cost, ends.

    Returns (next_state, reward, cost, terminated, truncated, info).
    """
    invalid = xp.logical_not(xp.isfinite(action))
    a = xp.where(invalid, state.prev_action, xp.clip(xp.where(invalid, 0.0, action), -1.0, 1.0))
    Tc = coolant_temperature(a, params)
    T0 = state.T + xp.where(state.t == state.disturbance_step, task.disturbance_magnitude, 0.0)
    ca1, T1 = integrate(state.ca, T0, Tc)
    tol_ca = CA_TOL * params.C_Af
    diverged = xp.logical_not(
        xp.isfinite(ca1) & xp.isfinite(T1)
        & (ca1 >= -tol_ca) & (ca1 <= xp.maximum(state.ca, params.C_Af) + tol_ca)
        & (T1 >= xp.minimum(xp.minimum(T0, Tc), params.T_f) - T_TOL) & (T1 <= task.divergence_temperature)
    )
    ca1 = xp.where(diverged, state.ca, ca1)
    T1 = xp.where(diverged, T0, T1)
    hard = T1 > task.hard_limit
    terminated = diverged | invalid | (hard & task.terminates_early)
    r = reward(ca1, T1, a, state.prev_action, state.t == 0, task, xp)
    r = r - task.termination_penalty * terminated
    t1 = state.t + 1
    c = cost(T1, task, xp)
    if task.termination_cost_rate:  # decided at trace time: the default task's program is unchanged
        c = c + task.termination_cost_rate * (task.horizon - t1) * terminated
    truncated = (t1 >= task.horizon) & xp.logical_not(terminated)
    nxt = CSTRState(ca=ca1, T=T1, prev_action=a, t=t1, disturbance_step=state.disturbance_step)
    info = {
        "cost": c,
        "coolant_temperature": Tc,
        "violation": T1 > task.soft_limit,
        "hard_violation": hard,
        "diverged": diverged,
        "invalid_action": invalid,
    }
    return nxt, r, c, terminated, truncated, info
