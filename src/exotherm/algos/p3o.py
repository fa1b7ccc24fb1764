"""P3O (Zhang et al. 2022; paper eqs. 9-10): OmniSafe 0.5.0 ``penalty_function/p3o.py``.

OmniSafe's ``PolicyGradient._update`` loop (critics and actor per minibatch, KL early stop
per pass, ``update_iters`` 10) with the actor loss, per minibatch,

    L = PPO clip loss on A_r (minus entropy_coef H)
        + kappa * ReLU(mean(ratio * A_c) + Jc - cost_limit)

with Jc the windowed mean EpCost of the logger (undiscounted, raw cost units) and an
UNclipped cost surrogate (OmniSafe's ``_loss_pi_cost``), see docs/algorithms.md.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from exotherm.algos import common, fused_update
from exotherm.algos import networks as nets


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim)


def p3o_cost_loss(ratio: Any, adv_c: Any, weight: Any, jc: Any, cost_limit: float, kappa: float):
    """OmniSafe's ``P3O._loss_pi_cost`` on arrays: kappa * relu(mean(ratio * A_c) + Jc - d).

    No finished episode yet (Jc NaN): no penalty (OmniSafe would produce NaN).
    """
    surr_cadv = common.wmean(ratio * adv_c, weight)
    pen = kappa * jnp.maximum(surr_cadv + (jc - cost_limit), 0.0)
    return jnp.where(jnp.isfinite(jc), pen, 0.0)


def _loss_from_dist(mean: Any, std: Any, mb: common.Minibatch, ctx: tuple):
    cfg, jc = ctx
    loss_r, aux = common.clip_surrogate_from_dist(mean, std, mb, mb.adv_r, cfg)
    ratio = jnp.exp(nets.gaussian_log_prob(mean, std, mb.act) - mb.logp)
    loss_c = p3o_cost_loss(ratio, mb.adv_c, mb.weight, jc, cfg.cost_limit, cfg.algo_cfgs.kappa)
    return loss_r + loss_c, aux


# a DistLoss: the engine runs actor and critics as one stacked network (same update, faster)
actor_loss = common.DistLoss(_loss_from_dist)


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    return fused_update.minibatch_update(key, state, batch, cfg, actor_loss, ctx=(cfg, batch.ep_cost))
