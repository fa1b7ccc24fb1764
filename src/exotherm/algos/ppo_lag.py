"""PPO-Lag (paper eqs. 3-5): OmniSafe 0.5.0 ``naive_lagrange/ppo_lag.py``.

Once per epoch, before the policy update, the Lagrange multiplier takes one optimiser
step (``lagrange_cfgs.lambda_optimizer``, lr ``lambda_lr``) on the loss
``-lambda * (Jc - cost_limit)`` with Jc the windowed mean EpCost (``batch.ep_cost``),
then is projected onto ``[0, lagrangian_upper_bound]``.  The policy update is PPO's
with the penalised advantage ``(A_r - lambda A_c) / (1 + lambda)`` using the updated
lambda.  ``Metrics/LagrangeMultiplier`` is the multiplier after this epoch's step.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from exotherm.algos import common


# Interim Lagrange (OmniSafe's ``omnisafe/common/lagrange.py``) until exotherm.algos.lagrange lands.
class _Lagrange:
    @staticmethod
    def init(lc: Any):
        lam = jnp.float32(max(lc.lagrangian_multiplier_init, 0.0))
        return (lam, common.ADAM.init(lam))

    @staticmethod
    def update(state, jc, lc: Any):
        lam, opt = state
        grad = -(jnp.asarray(jc, jnp.float32) - lc.cost_limit)  # d/dlam of -lam (Jc - d)
        if lc.lambda_optimizer == "Adam":
            upd, opt2 = common.ADAM.update(grad, opt, lam)
            new = lam - lc.lambda_lr * upd
        else:  # SGD
            new, opt2 = lam - lc.lambda_lr * grad, opt
        hi = jnp.inf if lc.lagrangian_upper_bound is None else lc.lagrangian_upper_bound
        new = jnp.clip(new, 0.0, hi)
        ok = jnp.isfinite(jc)  # no finished episode yet: keep lambda (OmniSafe would assert)
        return (jnp.where(ok, new, lam), jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), opt2, opt))

    @staticmethod
    def multiplier(state):
        return state[0]


lagrange = _Lagrange

NAME = "PPOLag"


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim, extra=lagrange.init(cfg.lagrange_cfgs))


def _actor_loss(actor: Any, mb: common.Minibatch, ctx: tuple):
    cfg, lam = ctx
    adv = (mb.adv_r - lam * mb.adv_c) / (1.0 + lam)
    return common.clip_surrogate_loss(actor, mb, adv, cfg)


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    lag = lagrange.update(state.extra, batch.ep_cost, cfg.lagrange_cfgs)
    lam = lagrange.multiplier(lag)
    state, metrics = common.minibatch_update(key, state._replace(extra=lag), batch, cfg, _actor_loss,
                                             ctx=(cfg, lam))
    metrics.update(common.single_value_stats("Metrics/LagrangeMultiplier", lam))
    return state, metrics
