"""PPO (unconstrained): OmniSafe 0.5.0 ``omnisafe/algorithms/on_policy/base/ppo.py``.

The policy loss is the clipped surrogate on the reward advantage,
``-mean(min(r A_r, clip(r, 1-eps, 1+eps) A_r)) - entropy_coef * H``, inside OmniSafe's
``PolicyGradient._update`` loop (:func:`exotherm.algos.common.minibatch_update`, run fused:
:mod:`exotherm.algos.fused_update`).
"""

from __future__ import annotations

from typing import Any

from exotherm.algos import common, fused_update


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim)


def _loss_from_dist(mean: Any, std: Any, mb: common.Minibatch, cfg: Any):
    return common.clip_surrogate_from_dist(mean, std, mb, mb.adv_r, cfg)


actor_loss = common.DistLoss(_loss_from_dist)


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    return fused_update.minibatch_update(key, state, batch, cfg, actor_loss, ctx=cfg)
