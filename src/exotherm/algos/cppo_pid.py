"""CPPOPID (Stooke, Achiam & Abbeel 2020): OmniSafe 0.5.0 ``pid_lagrange/cppo_pid.py``.

Once per epoch, before the policy update, the PID Lagrangian
(:func:`exotherm.algos.lagrange.pid_update`) turns Jc (the windowed mean EpCost) into the
multiplier lambda; then PPO's update with the penalised advantage
``(A_r - lambda A_c) / (1 + lambda)``.
"""

from __future__ import annotations

from typing import Any

from exotherm.algos import common, fused_update, ppo_lag
from exotherm.algos import lagrange as lg


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim, extra=lg.pid_init(cfg.lagrange_cfgs))


# PPO-Lag's clipped surrogate on (A_r - lam A_c) / (1 + lam): CPPOPID differs only in how lam is updated
actor_loss = ppo_lag.actor_loss


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    pid = lg.pid_update(state.extra, batch.ep_cost, cfg.lagrange_cfgs)
    lam = pid.multiplier
    state, metrics = fused_update.minibatch_update(key, state._replace(extra=pid), batch, cfg, actor_loss,
                                                   ctx=(cfg, lam))
    metrics["Metrics/LagrangeMultiplier"] = lam
    return state, metrics
