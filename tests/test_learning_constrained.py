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
        steps, norm, kl = h["Misc/AcceptanceStep"], h["Misc/FinalStepNorm"], h["Train/KL"]
        accepted = steps > 0
        assert ((steps >= 0) & (steps <= (20 if algo == "CPO" else 200))).all()
        # the line search's contract: an accepted candidate moves the actor within the trust region,
        # a search without one leaves it where it was (step 0)
        assert (norm[accepted] > 0).all() and (norm[~accepted] == 0).all()
        assert (kl[accepted] <= cfg.algo_cfgs.target_kl).all()
        assert (h["Metrics/EpCost"] > cfg.cost_limit).all()  # c = Jc - d > 0 in every epoch of this budget
        if algo == "CPO":
            # infeasible (case 0) every epoch: the pure cost step of KL size target_kl (to second
            # order), which lowers the cost surrogate and passes at the first trial
            assert (h["Misc/OptimCase"] == 0).all() and (steps == 1).all()
        else:
            # OmniSafe's PCPO with c ~ 2000 in raw units: the projected step overflows the log-std, so
            # a search fails on a non-finite KL, and one that passes does so only after shrinking the
            # step by 0.8**30 ~ 1e-3 or more; some epochs of each seed pass (the actor moves)
            assert not np.isfinite(kl[~accepted]).any()
            assert (steps[accepted] > 30).all() and accepted.any(0).all(), steps.T
    else:
        assert (h["Train/KL"] >= 0).all()


def _adam_replay(ep_cost: np.ndarray, lc) -> np.ndarray:
    """torch.optim.Adam (betas 0.9, 0.999, eps 1e-8) on the loss -lambda (Jc - d), clamped to [0, upper],
    over the epochs' logged Jc, in float64: lambda after each epoch, (epochs, seeds)."""
    lam = np.full(ep_cost.shape[1], max(lc.lagrangian_multiplier_init, 0.0))
    m, v, out = np.zeros_like(lam), np.zeros_like(lam), []
    for t, jc in enumerate(ep_cost.astype(np.float64), 1):
        g = -(jc - lc.cost_limit)
        m, v = 0.9 * m + 0.1 * g, 0.999 * v + 0.001 * g * g
        lam = lam - lc.lambda_lr / (1 - 0.9**t) * m / (np.sqrt(v) / np.sqrt(1 - 0.999**t) + 1e-8)
        lam = np.clip(lam, 0.0, lc.lagrangian_upper_bound)
        out.append(lam)
    return np.stack(out)


def test_multipliers_rise_while_cost_above_limit():
    for algo in ("FOCOPS", "CPPOPID"):
        cfg, h = _history(algo)
        lam, cost = h["Metrics/LagrangeMultiplier"], h["Metrics/EpCost"]
        assert (cost[:3] > cfg.cost_limit).all()
        init = cfg.lagrange_cfgs.lagrangian_multiplier_init if algo == "FOCOPS" else 0.0
        prev = np.vstack([np.full((1, lam.shape[1]), init), lam[:-1]])
        above = cost > cfg.cost_limit
        if algo == "FOCOPS":  # torch's Adam on -lambda (Jc - d), then the clamp to [0, 2]
            assert above.all()  # every epoch of this budget: lambda rises every epoch, never to the bound
            np.testing.assert_allclose(lam, _adam_replay(cost, cfg.lagrange_cfgs), rtol=1e-5)
            # Adam's first (bias-corrected) step is exactly lr in the gradient's sign: 0.001 + 0.035
            np.testing.assert_allclose(lam[0], init + cfg.lagrange_cfgs.lambda_lr, rtol=1e-6)
            assert (lam > prev).all() and (lam < 2.0).all()
        else:  # the integral term grows with Jc - d > 0
            assert (lam[above] > prev[above]).all()
        assert (lam >= 0).all()


def test_cpo_recovers_while_infeasible():
    cfg, h = _history("CPO")
    infeasible = h["Metrics/EpCost"] > cfg.cost_limit
    # c >= 0: case 0 (no feasible point in the trust region) or 1 (feasible recovery)
    assert np.isin(h["Misc/OptimCase"][infeasible], [0, 1]).all()
