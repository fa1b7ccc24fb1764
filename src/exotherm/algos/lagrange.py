"""Lagrange multipliers as pure JAX functions: OmniSafe 0.5.0's ``Lagrange`` and ``PIDLagrangian``.

Naive Lagrange (``omnisafe/common/lagrange.py``; PPOLag, FOCOPS)
    lambda is a learnable scalar initialised at ``max(lagrangian_multiplier_init, 0)``.  Once
    per epoch, before the policy update, with ``Jc`` the windowed mean episode cost,
    the loss ``L(lambda) = -lambda * (Jc - cost_limit)`` takes one step of the torch optimiser
    named by ``lambda_optimizer`` (``Adam``: torch defaults betas (0.9, 0.999), eps 1e-8,
    no weight decay; ``SGD``: plain ``lambda -= lr * grad``) with learning rate ``lambda_lr``;
    then lambda is clamped to ``[0, lagrangian_upper_bound]`` (no upper bound when it is
    None).  The gradient is ``dL/dlambda = -(Jc - cost_limit)``, so lambda grows while
    ``Jc > cost_limit``.  The optimiser's moments are kept across epochs and are not
    touched by the clamp (as torch's ``param.data.clamp_``).

PID Lagrangian (``omnisafe/common/pid_lagrange.py``; CPPOPID, Stooke et al. 2020)
    with ``delta = Jc - cost_limit``::

        I      <- max(0, I + ki * delta)                  (and min(1, .) if diff_norm)
        P      <- a_p * P + (1 - a_p) * delta              (EMA of the error)
        D_cost <- a_d * D_cost + (1 - a_d) * Jc            (EMA of the cost)
        d      =  max(0, D_cost - D_cost[pid_d_delay updates ago])   (0 before that many)
        lambda =  max(0, kp * P + I + kd * d)              (min(1, .) if diff_norm;
                                                            min(penalty_max, .) only if
                                                            neither sum_norm nor diff_norm)

    ``I`` starts at ``lagrangian_multiplier_init`` and lambda at 0 (it only takes its first
    value at the first update).  OmniSafe keeps the delayed costs in a
    ``deque(maxlen=pid_d_delay)`` seeded with one 0.0 and reads its oldest entry before
    appending; a buffer of ``pid_d_delay`` zeros shifted left on each append reads the
    same values.

When ``Jc`` is NaN (no episode finished yet) both updates leave their state unchanged
(OmniSafe's PPOLag asserts instead; with Table 3's 5000-step epochs and 300-step
episodes this never happens).  OmniSafe computes the PID update in Python float64;
here it is float32.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Array = Any

ADAM_BETA1, ADAM_BETA2, ADAM_EPS = 0.9, 0.999, 1e-8


class LagrangeState(NamedTuple):
    multiplier: Array  # () float32, lambda
    exp_avg: Array  # () Adam first moment
    exp_avg_sq: Array  # () Adam second moment
    step: Array  # () int32, number of optimiser steps taken


class PIDState(NamedTuple):
    multiplier: Array  # () lambda, OmniSafe's _cost_penalty
    pid_i: Array  # () integral term I
    delta_p: Array  # () EMA of (Jc - cost_limit)
    cost_d: Array  # () EMA of Jc
    cost_ds: Array  # (pid_d_delay,) past cost_d values, oldest first


def penalised_advantage(adv_r: Array, adv_c: Array, multiplier: Array) -> Array:
    """OmniSafe's ``_compute_adv_surrogate`` of PPOLag/CPPOPID/FOCOPS: (A_r - lambda A_c) / (1 + lambda)."""
    return (adv_r - multiplier * adv_c) / (1.0 + multiplier)


# ----------------------------------------------------------------------------- naive Lagrange


def lagrange_init(lc: Any) -> LagrangeState:
    """Initial state from ``cfg.lagrange_cfgs``."""
    f32 = jnp.float32
    lam0 = max(float(lc.lagrangian_multiplier_init), 0.0)
    return LagrangeState(f32(lam0), f32(0.0), f32(0.0), jnp.int32(0))


def lagrange_loss(multiplier: Array, ep_cost: Array, cost_limit: float) -> Array:
    """OmniSafe's ``compute_lambda_loss``: -lambda * (Jc - cost_limit)."""
    return -multiplier * (ep_cost - cost_limit)


def lagrange_update(state: LagrangeState, ep_cost: Array, lc: Any) -> LagrangeState:
    """One ``update_lagrange_multiplier(Jc)``: an optimiser step on the lambda loss, then the clamp."""
    ep_cost = jnp.asarray(ep_cost, jnp.float32)
    grad = jax.grad(lagrange_loss)(state.multiplier, ep_cost, float(lc.cost_limit))
    lr = float(lc.lambda_lr)
    opt = lc.lambda_optimizer
    if opt == "Adam":
        step = state.step + 1
        m = ADAM_BETA1 * state.exp_avg + (1.0 - ADAM_BETA1) * grad
        v = ADAM_BETA2 * state.exp_avg_sq + (1.0 - ADAM_BETA2) * grad * grad
        # 1 - beta**t without float32 cancellation (torch computes it in Python float64)
        t = step.astype(jnp.float32)
        bc1 = -jnp.expm1(t * math.log(ADAM_BETA1))
        bc2 = -jnp.expm1(t * math.log(ADAM_BETA2))
        denom = jnp.sqrt(v) / jnp.sqrt(bc2) + ADAM_EPS
        lam = state.multiplier - (lr / bc1) * m / denom
    elif opt == "SGD":
        step, m, v = state.step + 1, state.exp_avg, state.exp_avg_sq
        lam = state.multiplier - lr * grad
    else:  # rejected by the config loader already
        raise ValueError(f"lagrange_cfgs.lambda_optimizer {opt!r} is not implemented (Adam, SGD)")
    upper = lc.lagrangian_upper_bound
    lam = jnp.maximum(lam, 0.0)
    if upper is not None:
        lam = jnp.minimum(lam, float(upper))
    new = LagrangeState(lam.astype(jnp.float32), m, v, step.astype(jnp.int32))
    ok = jnp.isfinite(ep_cost)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, state)


# ----------------------------------------------------------------------------- PID Lagrangian


def pid_init(lc: Any) -> PIDState:
    """Initial state from ``cfg.lagrange_cfgs`` (CPPOPID)."""
    f32 = jnp.float32
    return PIDState(
        multiplier=f32(0.0),
        pid_i=f32(lc.lagrangian_multiplier_init),
        delta_p=f32(0.0),
        cost_d=f32(0.0),
        cost_ds=jnp.zeros((int(lc.pid_d_delay),), f32),
    )


def pid_update(state: PIDState, ep_cost: Array, lc: Any) -> PIDState:
    """One ``PIDLagrangian.pid_update(Jc)``."""
    ep_cost = jnp.asarray(ep_cost, jnp.float32)
    delta = ep_cost - float(lc.cost_limit)
    pid_i = jnp.maximum(0.0, state.pid_i + delta * float(lc.pid_ki))
    if lc.diff_norm:
        pid_i = jnp.clip(pid_i, 0.0, 1.0)
    a_p = float(lc.pid_delta_p_ema_alpha)
    delta_p = state.delta_p * a_p + (1.0 - a_p) * delta
    a_d = float(lc.pid_delta_d_ema_alpha)
    cost_d = state.cost_d * a_d + (1.0 - a_d) * ep_cost
    pid_d = jnp.maximum(0.0, cost_d - state.cost_ds[0])
    pid_o = float(lc.pid_kp) * delta_p + pid_i + float(lc.pid_kd) * pid_d
    penalty = jnp.maximum(0.0, pid_o)
    if lc.diff_norm:
        penalty = jnp.minimum(1.0, penalty)
    if not (lc.diff_norm or lc.sum_norm):
        penalty = jnp.minimum(penalty, float(lc.penalty_max))
    cost_ds = jnp.concatenate([state.cost_ds[1:], cost_d[None]])
    new = PIDState(penalty, pid_i, delta_p, cost_d, cost_ds)
    ok = jnp.isfinite(ep_cost)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, state)
