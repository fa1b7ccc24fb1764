"""FOCOPS (Zhang, Vuong & Ross 2020; paper eqs. 7-8): OmniSafe 0.5.0 ``first_order/focops.py``.

Once per epoch, before the policy update, the multiplier nu (OmniSafe's ``Lagrange`` with
``lagrangian_upper_bound``, :mod:`exotherm.algos.lagrange`) takes one optimiser step on
``-nu (Jc - cost_limit)`` and is clamped to ``[0, lagrangian_upper_bound]``.  Then
OmniSafe's ``PolicyGradient._update`` loop (critics and actor per minibatch, KL early stop
per pass) with the actor loss, per minibatch,

    A    = (A_r - nu A_c) / (1 + nu)
    kl_i = KL(pi_theta(.|s_i) || pi_old(.|s_i))          (summed over action dims)
    m_i  = 1{kl_i <= focops_eta}                          (on the detached kl)
    L    = mean_{i,j}[(kl_i - ratio_j A_j / focops_lam) * m_i] - entropy_coef H
         = mean_i(m_i kl_i) - mean_i(m_i) * mean_j(ratio_j A_j) / focops_lam - entropy_coef H

where pi_old is the policy before this epoch's update.  The double mean is OmniSafe's
broadcasting: its ``kl`` has shape (B, 1) (``sum(-1, keepdim=True)``) while ``ratio * adv``
has shape (B,), so ``(kl - ratio * adv / lam) * mask`` is a (B, B) matrix whose mean is
taken; the indicator thus scales the whole advantage term by the kept fraction instead of
dropping the advantage of each far-off sample (the FOCOPS paper's per-sample indicator).
``clip`` is in OmniSafe's FOCOPS.yaml but unused by this loss.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from exotherm.algos import common, fused_update
from exotherm.algos import lagrange as lg
from exotherm.algos import networks as nets


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim, extra=lg.lagrange_init(cfg.lagrange_cfgs))


def focops_loss(mean: Any, std: Any, old_mean: Any, old_std: Any, act: Any, logp_old: Any, adv: Any,
                weight: Any, focops_lam: float, focops_eta: float, entropy_coef: float = 0.0):
    """OmniSafe's ``FOCOPS._loss_pi`` on arrays (the (B, B) broadcast, see the module docstring).

    ``weight`` is 1 for real rows and 0 for padding; means are over the real rows.  Returns
    (loss, entropy, mean ratio).
    """
    logp = nets.gaussian_log_prob(mean, std, act)
    ratio = jnp.exp(logp - logp_old)
    std_b = jnp.broadcast_to(std, mean.shape)
    kl = nets.gaussian_kl(mean, std_b, old_mean, jnp.broadcast_to(old_std, mean.shape))  # KL(new || old)
    keep = (jax.lax.stop_gradient(kl) <= focops_eta).astype(jnp.float32)
    # mean over (i, j) of (kl_i - ratio_j adv_j / lam) * keep_i, without building the matrix
    loss = common.wmean(keep * kl, weight) - common.wmean(keep, weight) * common.wmean(ratio * adv, weight) / focops_lam
    entropy = jnp.mean(nets.gaussian_entropy(std_b))  # torch: entropy().mean() over (B, act_dim)
    return loss - entropy_coef * entropy, entropy, common.wmean(ratio, weight)


def _loss_from_dist(mean: Any, std: Any, mb: common.Minibatch, ctx: tuple):
    cfg, nu, old_actor = ctx
    old_mean, old_std = jax.lax.stop_gradient(nets.actor_dist(old_actor, mb.obs, cfg.model_cfgs.actor.activation))
    adv = lg.penalised_advantage(mb.adv_r, mb.adv_c, nu)
    a = cfg.algo_cfgs
    loss, entropy, ratio = focops_loss(mean, std, old_mean, old_std, mb.act, mb.logp, adv, mb.weight,
                                       a.focops_lam, a.focops_eta, a.entropy_coef)
    return loss, {"entropy": entropy, "ratio": ratio}


# a DistLoss: the engine runs actor and critics as one stacked network (same update, faster)
actor_loss = common.DistLoss(_loss_from_dist)


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    lag = lg.lagrange_update(state.extra, batch.ep_cost, cfg.lagrange_cfgs)
    nu = lag.multiplier
    old_actor = jax.lax.stop_gradient(state.params.actor)
    state, metrics = fused_update.minibatch_update(key, state._replace(extra=lag), batch, cfg, actor_loss,
                                                   ctx=(cfg, nu, old_actor))
    metrics["Metrics/LagrangeMultiplier"] = nu
    return state, metrics
