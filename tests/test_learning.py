"""Learning on a CI-sized budget: PPO and PPO-Lag improve return per step; PPO-Lag raises lambda.

Table 3 settings except a small epoch (1000 steps) and 12 epochs, 3 seeds vmapped.
Return per step is the windowed EpRet / EpLen: early episodes end in a runaway after a
few steps, so EpRet alone is not a measure of control quality.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from exotherm.algos.engine import Engine
from exotherm.experiments.train import resolve_config

pytestmark = pytest.mark.slow  # minutes of training: `make test-slow`

SEEDS = [0, 1, 2]
EPOCHS = 12
SPE = 1000


@functools.cache
def _history(algo: str):
    cfg = resolve_config(algo, SEEDS, SPE * 100, {"algo_cfgs.steps_per_epoch": SPE})
    eng = Engine(cfg)
    carry = eng.init(SEEDS)
    rows = []
    for _ in range(EPOCHS):
        carry, m = eng.epoch(carry)
        rows.append(jax.device_get(m))
    return cfg, {k: np.stack([r[k] for r in rows]) for k in rows[0]}  # (epochs, seeds)


@pytest.fixture(scope="module", params=["PPO", "PPOLag"])
def history(request):
    return request.param, *_history(request.param)


def test_return_per_step_improves(history):
    algo, _, h = history
    per_step = h["Metrics/EpRet"] / h["Metrics/EpLen"]
    first, last = per_step[:2].mean(), per_step[-3:].mean()
    assert np.isfinite(per_step).all()
    assert last > first + 0.2 * abs(first), (algo, per_step.mean(1))
    # and the episodes last longer (fewer runaways)
    assert h["Metrics/EpLen"][-3:].mean() > 2 * h["Metrics/EpLen"][:2].mean()


def test_update_statistics_are_sane(history):
    algo, cfg, h = history
    assert (h["Train/StopIter"] >= 1).all() and (h["Train/StopIter"] <= cfg.algo_cfgs.update_iters).all()
    assert np.isfinite(h["Loss/Loss_pi"]).all() and np.isfinite(h["Loss/Loss_reward_critic"]).all()
    assert (h["Train/KL"] >= 0).all()
    assert ("Metrics/LagrangeMultiplier" in h) == (algo == "PPOLag")
    assert ("Loss/Loss_cost_critic" in h) == bool(cfg.algo_cfgs.use_cost)


def test_ppo_lag_raises_lambda_while_cost_above_limit():
    cfg, h = _history("PPOLag")
    lam = h["Metrics/LagrangeMultiplier"]
    cost = h["Metrics/EpCost"]
    limit = cfg.lagrange_cfgs.cost_limit
    above = cost > limit
    assert above[:3].all()  # the untrained policy runs away: far above d = 80
    prev = np.vstack([np.full((1, lam.shape[1]), cfg.lagrange_cfgs.lagrangian_multiplier_init), lam[:-1]])
    assert (lam[above] > prev[above]).all()
    assert (lam >= 0).all()
