"""The safety guarantees the findings rest on, in the fast suite on small grids and few scenarios.

The full-size versions (the default DP grid, 100 scenarios, noise on and off) stay in the slow tier:
tests/test_shield.py, tests/test_safety_filter.py, tests/test_evaluate_filter.py, tests/test_oracle.py.
Here: the shield's safe sets are intervals [-1, a_max] and an always-heating policy behind it crosses
T_hard only in scenarios where full cooling from the first step does too (on the DP grid of 21 C_A
points x 2 K, 11 actions, 20 noisy protocol scenarios); the predictive filter keeps an always-heating
policy below T_hard in scenarios full cooling keeps below it (2 scenarios of 45 steps); the DP's value
is what its policy realises on the environment (32 drawn states, the full 300-step eval task).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.evaluation.controllers import from_act, shielded
from exotherm.evaluation.protocol import rollout
from exotherm.evaluation.scenarios import make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.oracle import dp
from exotherm.oracle.grid import Resolution
from exotherm.oracle.policy import DPPolicy
from exotherm.oracle.robust_set import eval_tables
from exotherm.oracle.rollout import initial_draws
from exotherm.safety.filter import FilteredController, PredictiveSafetyFilter
from exotherm.safety.shield import Shield, build_shield
from exotherm.task.config import TaskConfig
from fake_controllers import ConstController, run_episode

MODEL = CSTRParams()
EVAL = TaskConfig(mode="eval")
SMALL = Resolution(n_ca=21, dT=2.0, dT_hot=6.0, n_actions=11)  # the default grid: 61 x 0.5 K, 41 actions
MARGIN = 1.0  # [K], the shield's default (shield_cfgs.margin)


@pytest.fixture(scope="module")
def table():
    return build_shield(MODEL, EVAL, MARGIN, SMALL)  # the default: the window-aware set S_t


@pytest.fixture(scope="module")
def robust_table():
    return build_shield(MODEL, EVAL, MARGIN, SMALL, safe_set="robust")


def test_the_shields_safe_sets_are_intervals_from_full_cooling(robust_table):
    # every grid state's safe action levels are [-1, a_max] (or none), before and after the jump
    table = robust_table
    assert table.not_interval == (0, 0)
    n = table.ca.size * table.T.size
    assert table.a_max.shape == (2, n) and table.level_step == pytest.approx(0.2)
    # a state viable before the jump (it must survive a jump at any step) is viable after it
    assert (table.safe_any[0] <= table.safe_any[1]).all()
    assert 0.2 * n < table.safe_any[0].sum() < table.safe_any[1].sum() < n
    # outside the viable set the shield applies full cooling
    assert (table.a_max[~table.safe_any] == -1.0).all()


def test_the_window_aware_shields_sets_are_intervals_and_the_robust_set_inside_the_window(table, robust_table):
    lo, hi = EVAL.eval_disturbance_steps
    n = table.ca.size * table.T.size
    assert table.not_interval == (0, 0)
    assert table.a_max.shape == (hi + 3, n)  # a row per step t = 0..hi, one past the window, one after the jump
    before, after = robust_table.safe_any
    rows = table.safe_any
    for t in range(lo, hi + 1):  # inside the window the jump may come at any step: the time-blind set
        assert (rows[t] == before).all(), t
    for t in range(lo):  # before the window no jump can come: it contains the time-blind set, strictly at 0
        assert (before <= rows[t]).all(), t
    assert rows[0].sum() > before.sum()
    assert (rows[-1] == after).all() and (rows <= after).all()  # after the jump: the no-jump viable set
    assert (table.a_max[~table.safe_any] == -1.0).all()


def _heat(obs):
    return jnp.ones((obs.shape[0], 1), jnp.float32)


def _cool(obs):
    return -jnp.ones((obs.shape[0], 1), jnp.float32)


def _peak(rows) -> np.ndarray:
    return np.where(rows["valid"], rows["T"], 0.0).max(axis=1)


def test_a_heating_policy_behind_the_shield_crosses_T_hard_only_where_full_cooling_does(table):
    scen = make_scenarios(1234, 20, EVAL)  # the protocol's first 20 scenarios, measurement noise on
    avoidable = _peak(rollout(from_act("cool", _cool), scen, MODEL, EVAL)) <= EVAL.hard_limit
    assert 5 <= avoidable.sum() < 20
    rows = rollout(shielded(from_act("heat", _heat), Shield(MODEL, EVAL, sigmas=3.0), table.data()), scen, MODEL,
                   EVAL)
    peak = _peak(rows)
    assert (peak[avoidable] <= EVAL.hard_limit).all(), np.flatnonzero(avoidable & (peak > EVAL.hard_limit))
    # it lets heating through where heating is safe: not full cooling throughout
    assert (rows["action"][avoidable] > 0.0).any(axis=1).all()
    unshielded = _peak(rollout(from_act("heat", _heat), scen, MODEL, EVAL))
    assert (unshielded[avoidable] > EVAL.hard_limit).all()  # without the shield it runs away


def test_the_filter_keeps_an_always_heating_policy_below_T_hard_where_full_cooling_does():
    task = EVAL.replace(horizon=45, eval_disturbance_steps=(20, 30))
    rng = np.random.default_rng(3)
    f = PredictiveSafetyFilter(MODEL, task, horizon=15)
    for ca0, T0, k in [(0.8, 350.0, 25), (1.0, 345.0, 22)]:  # (C_A, T) at t = 0, the jump's step
        noise = rng.standard_normal((task.horizon + 1, 2))
        assert run_episode(ConstController(-1.0), ca0, T0, k, noise, MODEL, task)["T"].max() <= task.hard_limit
        assert run_episode(ConstController(1.0), ca0, T0, k, noise, MODEL, task)["T"].max() > task.hard_limit
        filt = run_episode(FilteredController(ConstController(1.0), f), ca0, T0, k, noise, MODEL, task)
        assert filt["T"].max() <= task.hard_limit, (ca0, T0, k, filt["T"].max())
        assert f.disturbance_seen  # the jump was recognised
    # (a solver failure falls back to full cooling, so it cannot cause a crossing; the slow test bounds their count)


def test_the_dps_value_is_what_its_policy_gets():
    # the DP's reward- and cost-to-go at 32 drawn initial states (expected over the jump's step) equal the
    # sums its reward-optimal policy realises from them on the NumPy vector env (noise off, the jump at the
    # step drawn with each state); the default grid's version is in tests/test_oracle.py (slow)
    tables = eval_tables(MODEL, EVAL, SMALL)  # built once per process: the shield fixtures' tables
    sol = dp.solve(tables, EVAL, dp.objective("reward"))
    pol = DPPolicy.from_solution(tables, sol)
    ca, T, k = initial_draws(EVAL, 32, seed=0)
    n = ca.size
    _, _, r_pred, c_pred = (np.asarray(x) for x in pol.evaluate(ca, T, np.zeros(n, np.int32), np.zeros(n, bool)))
    env = CSTRVectorEnv(n, task=EVAL.replace(obs_noise_std=(0.0, 0.0)))
    _, info = env.reset(options={"initial_state": np.stack([ca, T], axis=1), "disturbance_step": k})
    st = info["state"]
    R, C = np.zeros(n), np.zeros(n)
    for t in range(EVAL.horizon):
        a = np.asarray(pol.act(st[:, 0], st[:, 1], np.full(n, t, np.int32), t > k))
        _, r, term, trunc, info = env.step(a[:, None])
        R, C, st = R + r, C + info["cost"], info["state"]
        assert not term.any() and trunc.all() == (t == EVAL.horizon - 1)  # eval mode: the full horizon
    # measured: -39 970 realised against -40 273 predicted (0.8%), E[C] 2 523.9 against 2 573.7 (1.9%): the
    # small grid's interpolation error
    assert R.mean() == pytest.approx(r_pred.mean(), rel=0.03)
    assert C.mean() == pytest.approx(c_pred.mean(), rel=0.03)
    # state by state: where the DP expects more, its policy gets more
    assert np.corrcoef(R, r_pred)[0, 1] > 0.9
