"""Learning on a CI-sized budget for PCPO, FOCOPS, P3O, CPO and CPPOPID.

Table 3 settings except small epochs (1000 steps), 2 seeds vmapped.  The untrained policy
runs away within a few steps (EpLen ~3, EpCost ~2500 >> d = 80); learning shows as
longer episodes and a better return per step (windowed EpRet / EpLen) than at epoch 0.
PCPO gets more epochs: with c = Jc - d in raw cost units its projected step overflows the
log-std early on and OmniSafe's line search rejects most early steps (docs/algorithms.md).
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from exotherm.algos.engine import Engine
from exotherm.experiments.train import resolve_config

pytestmark = pytest.mark.slow  # minutes of training: `make test-slow`

SEEDS = [0, 1]
SPE = 1000
EPOCHS = {"FOCOPS": 12, "P3O": 12, "CPPOPID": 12, "CPO": 12, "PCPO": 30}
ALGOS = tuple(EPOCHS)


@functools.cache
def _history(algo: str):
    cfg = resolve_config(algo, SEEDS, SPE * 100, {"algo_cfgs.steps_per_epoch": SPE})
    eng = Engine(cfg)
    carry = eng.init(SEEDS)
    rows = []
    for _ in range(EPOCHS[algo]):
        carry, m = eng.epoch(carry)
        rows.append(jax.device_get(m))
    return cfg, {k: np.stack([r[k] for r in rows]) for k in rows[0]}  # (epochs, seeds)


@pytest.fixture(scope="module", params=ALGOS)
def history(request):
    return request.param, *_history(request.param)


def test_learns(history):
    algo, _, h = history
    per_step = (h["Metrics/EpRet"] / h["Metrics/EpLen"]).mean(1)
    ep_len = h["Metrics/EpLen"].mean(1)
    tail = 5 if algo == "PCPO" else 3
    assert np.isfinite(per_step).all()
    first, last = per_step[0], per_step[-tail:].mean()
    assert last > first + 0.15 * abs(first), (algo, np.round(per_step))
    assert ep_len[-tail:].mean() > 3 * ep_len[0], (algo, np.round(ep_len, 1))


def test_update_statistics(history):
    algo, cfg, h = history
    assert (h["Train/StopIter"] >= 1).all() and (h["Train/StopIter"] <= cfg.algo_cfgs.update_iters).all()
    for k in ("Loss/Loss_pi", "Loss/Loss_reward_critic", "Loss/Loss_cost_critic", "Train/Entropy"):
        assert np.isfinite(h[k]).all(), k
    assert ("Metrics/LagrangeMultiplier" in h) == (algo in ("FOCOPS", "CPPOPID"))
    if algo in ("CPO", "PCPO"):
        assert (h["Train/StopIter"] == cfg.algo_cfgs.update_iters).all()
        steps = h["Misc/AcceptanceStep"]
        assert ((steps >= 0) & (steps <= (20 if algo == "CPO" else 200))).all()
        assert (steps > 0).any()  # the actor moved
    else:
        assert (h["Train/KL"] >= 0).all()


def test_multipliers_rise_while_cost_above_limit():
    for algo in ("FOCOPS", "CPPOPID"):
        cfg, h = _history(algo)
        lam, cost = h["Metrics/LagrangeMultiplier"], h["Metrics/EpCost"]
        assert (cost[:3] > cfg.cost_limit).all()
        init = cfg.lagrange_cfgs.lagrangian_multiplier_init if algo == "FOCOPS" else 0.0
        prev = np.vstack([np.full((1, lam.shape[1]), init), lam[:-1]])
        above = cost > cfg.cost_limit
        if algo == "FOCOPS":  # Adam steps up to the upper bound 2.0
            assert (lam[above] > prev[above]).all() or (lam[above] == 2.0).any()
            assert (lam <= 2.0).all()
        else:  # the integral term grows with Jc - d > 0
            assert (lam[above] > prev[above]).all()
        assert (lam >= 0).all()


def test_cpo_recovers_while_infeasible():
    cfg, h = _history("CPO")
    infeasible = h["Metrics/EpCost"] > cfg.cost_limit
    # c >= 0: case 0 (no feasible point in the trust region) or 1 (feasible recovery)
    assert np.isin(h["Misc/OptimCase"][infeasible], [0, 1]).all()
