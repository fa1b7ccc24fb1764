"""PPO-Lag (paper eqs. 3-5): OmniSafe 0.5.0 ``naive_lagrange/ppo_lag.py``.

Once per epoch, before the policy update, the Lagrange multiplier takes one optimiser
step on ``-lambda * (Jc - cost_limit)`` with Jc the windowed mean EpCost
(``batch.ep_cost``) and is projected onto ``[0, lagrangian_upper_bound]``
(:func:`exotherm.algos.lagrange.lagrange_update`).  The policy update is PPO's with the
penalised advantage ``(A_r - lambda A_c) / (1 + lambda)`` using the updated lambda.
``Metrics/LagrangeMultiplier`` is the multiplier after this epoch's step.
"""

from __future__ import annotations

from typing import Any

from exotherm.algos import common, fused_update
from exotherm.algos import lagrange as lg


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim, extra=lg.lagrange_init(cfg.lagrange_cfgs))


def _loss_from_dist(mean: Any, std: Any, mb: common.Minibatch, ctx: tuple):
    cfg, lam = ctx
    return common.clip_surrogate_from_dist(mean, std, mb, lg.penalised_advantage(mb.adv_r, mb.adv_c, lam), cfg)


actor_loss = common.DistLoss(_loss_from_dist)


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    lag = lg.lagrange_update(state.extra, batch.ep_cost, cfg.lagrange_cfgs)
    state, metrics = fused_update.minibatch_update(key, state._replace(extra=lag), batch, cfg, actor_loss,
                                                   ctx=(cfg, lag.multiplier))
    metrics.update(common.single_value_stats("Metrics/LagrangeMultiplier", lag.multiplier))
    return state, metrics
