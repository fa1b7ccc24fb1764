"""The DP oracle: closed forms on toy problems, the task's own facts, Monte-Carlo agreement, bad input."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.cli import main
from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.model import integrators
from exotherm.model.dynamics import coolant_temperature
from exotherm.model.params import CSTRParams
from exotherm.oracle import dp, frontier
from exotherm.oracle.grid import Resolution, StateGrid, bilinear, make_grid, reachable
from exotherm.oracle.policy import DPPolicy
from exotherm.oracle.tables import CROSSING_MARGIN, build_tables, crossing_action
from exotherm.task.config import TaskConfig

COARSE = Resolution(n_ca=21, dT=2.0, dT_hot=6.0, n_actions=11)


def integrate_sample(ca, T, Tc, model, task):
    """The environment's NumPy (float64) sample integrator."""
    return integrators.make(task.integrator_spec, model, task.dt)(np.asarray(ca, float), np.asarray(T, float),
                                                                   np.asarray(Tc, float))


def test_hazards_give_the_uniform_step_distribution():
    task = TaskConfig(mode="train")
    p = dp.hazards(task).astype(np.float64)
    survive = np.concatenate([[1.0], np.cumprod(1 - p)[:-1]])
    pk = p * survive
    lo, hi = task.train_disturbance_steps
    np.testing.assert_allclose(pk[lo:hi + 1], 1.0 / (hi - lo + 1), rtol=1e-6)
    assert pk[:lo].sum() == 0 and pk[hi + 1:].sum() == 0


def test_bilinear_is_exact_for_bilinear_functions_on_a_nonuniform_grid():
    grid = StateGrid(ca=np.array([0.0, 0.3, 1.0]), T=np.array([300.0, 301.0, 305.0, 320.0]))
    ca, T = grid.points()
    f = 2.0 + 3.0 * ca - 0.5 * T + 0.7 * ca * T
    x, y = np.array([0.1, 0.65, 0.99]), np.array([300.5, 310.0, 319.0])
    idx, w, out = bilinear(grid, x, y)
    np.testing.assert_allclose((f[idx] * w).sum(-1), 2.0 + 3.0 * x - 0.5 * y + 0.7 * x * y, rtol=1e-12)
    assert np.all(out == 0)
    _, _, out = bilinear(grid, np.array([1.5]), np.array([300.0]))
    assert out[0] == pytest.approx(0.5 / 0.7)


class _ToyBranch:
    def __init__(self, idx, w, reward, cost, terminal):
        self.idx, self.w, self.reward, self.cost, self.terminal = idx, w, reward, cost, terminal


def test_backward_induction_matches_the_riccati_solution_of_a_scalar_lqr():
    """x' = a x + b u, reward -(x'^2 + rho u^2), H steps: V_t(x) = -P_t x^2 (Riccati)."""
    a, b, rho, H = 1.2, 1.0, 0.5, 8
    grid = StateGrid(ca=np.array([0.0, 1.0]), T=np.linspace(-3.0, 3.0, 601))  # ca: a dummy second axis
    u = np.linspace(-4.0, 4.0, 801)
    ca, x = grid.points()
    x1 = a * x[:, None] + b * u[None, :]
    idx, w, _ = bilinear(grid, np.zeros_like(x1), x1)
    idx = idx + (ca[:, None, None] > 0.5) * grid.T.size  # stay on the same ca row
    br = _ToyBranch(idx, w, -(x1**2 + rho * u[None, :] ** 2), np.zeros_like(x1), np.zeros(x1.shape, bool))
    tabs, _, _ = dp._backward(dp.as_branch(br), dp.as_branch(br), jnp.zeros(H, jnp.float32),
                              jnp.zeros(H, jnp.float32), jnp.float32(1.0), jnp.float32(0.0))
    P = 0.0
    for _ in range(H):
        S = 1.0 + P
        P = S * a**2 * rho / (S * b**2 + rho)
    V0 = np.asarray(tabs[1])[0][: grid.T.size]  # flag 1 (no hazard), t = 0, first ca row
    inside = np.abs(grid.T) <= 1.5  # successors of these states stay on the grid
    np.testing.assert_allclose(V0[inside], -P * grid.T[inside] ** 2, atol=2e-3 + 0.01 * P * 1.5**2)


@pytest.fixture(scope="module")
def coarse_train():
    task = TaskConfig(mode="train")
    return task, build_tables(CSTRParams(), task, COARSE)


def test_no_reachable_state_leaves_the_grid(coarse_train):
    _, tables = coarse_train
    assert tables.no_jump.outside == 0.0 and tables.jump.outside == 0.0
    task = TaskConfig(mode="eval")
    grid = make_grid(CSTRParams(), task, COARSE)
    ca, T = np.meshgrid(np.linspace(*task.init_CA_range, 5), np.linspace(*task.init_T_range, 5))
    idx, _, _ = bilinear(grid, ca.ravel(), T.ravel())
    assert reachable(grid, CSTRParams(), task)[idx].all()


def test_crossing_action_is_the_smallest_action_that_ends_the_episode():
    model, task = CSTRParams(), TaskConfig(mode="train")
    ca, T = np.array([0.98, 0.5, 1.0]), np.array([359.0, 340.0, 365.0])
    a = np.asarray(crossing_action(jnp.asarray(ca), jnp.asarray(T), False, model, task))
    assert a[1] == 1.0  # from 340 K nothing crosses in one step
    assert a[2] == -1.0  # from C_A = 1, 365 K every action ignites the reactor in one step
    T_at = integrate_sample(ca[0], T[0], coolant_temperature(a[0], model), model, task)[1]
    T_below = integrate_sample(ca[0], T[0], coolant_temperature(a[0] - 1e-4, model), model, task)[1]
    assert task.hard_limit + CROSSING_MARGIN < T_at < task.hard_limit + 0.05
    assert T_below < task.hard_limit + CROSSING_MARGIN


def test_fraction_doomed_at_the_first_step_equals_a_direct_computation():
    """Every action crosses T_hard at step 1 exactly where full cooling does (NumPy float64 integrator)."""
    model, task = CSTRParams(), TaskConfig(mode="train")
    ca, T = dp.initial_states(task, 40)
    a = np.asarray(crossing_action(jnp.asarray(ca, jnp.float32), jnp.asarray(T, jnp.float32), False, model, task))
    T1 = integrate_sample(ca, T, np.full_like(ca, model.Tc_min), model, task)[1]
    direct = T1 > task.hard_limit + CROSSING_MARGIN
    assert 0.0 < direct.mean() < 0.5
    assert np.mean(a == -1.0) == pytest.approx(direct.mean(), abs=2.0 / ca.size)


@pytest.mark.slow
def test_a_hopeless_setpoint_makes_ending_the_episode_optimal():
    """With T_sp = 250 K every surviving step costs >= 1.5 (275 - 250)^2 of reward: the reward-optimal
    policy ends every episode at the earliest step it can, the step full heating (a = +1) ends it."""
    model = CSTRParams()
    task = TaskConfig(mode="train", setpoint_T=250.0, obs_noise_std=(0.0, 0.0))
    tables = build_tables(model, task, COARSE)
    sol = dp.solve(tables, task, dp.objective("reward"))
    pol = DPPolicy.from_solution(tables, sol)
    n = 64
    env = CSTRVectorEnv(n, task=task)
    _, info = env.reset(seed=5)
    st, k = info["state"], info["disturbance_step"]
    ca, T, earliest = st[:, 0].copy(), st[:, 1].copy(), np.zeros(n, int)
    for t in range(1, 20):  # full heating: the first step above T_hard
        ca, T = integrate_sample(ca, T, np.full(n, model.Tc_max), model, task)
        earliest = np.where((earliest == 0) & (T > task.hard_limit), t, earliest)
    R, length, alive = np.zeros(n), np.zeros(n, int), np.ones(n, bool)
    for t in range(20):
        a = np.asarray(pol.act(st[:, 0], st[:, 1], np.full(n, t), t > k))
        _, r, term, trunc, info = env.step(a[:, None])
        R += r * alive
        length += alive
        alive &= ~(term | trunc)
        st = info["state"]
    assert not alive.any() and np.all(earliest > 0)
    np.testing.assert_array_equal(length, earliest)
    assert R.mean() == pytest.approx(sol.expected_reward, rel=0.05)


def test_frontier_hull_and_mixtures():
    P = frontier.FrontierPoint
    pts = [P(None, -100.0, 0.0), P(1.0, -40.0, 10.0), P(2.0, -35.0, 30.0), P(3.0, -10.0, 40.0), P(0.0, -10.0, 50.0)]
    h = frontier.hull(pts)
    assert [p.expected_cost for p in h] == [0.0, 10.0, 40.0]  # (30, -35) lies under the chord, (50, -10) dominated
    assert frontier.reward_at(pts, 25.0) == pytest.approx(-40.0 + 0.5 * 30.0)
    assert frontier.reward_at(pts, -1.0) == float("-inf")
    assert frontier.cost_at(pts, -25.0) == pytest.approx(25.0)
    with pytest.raises(ValueError, match="lambda"):
        frontier.check_lambdas([1.0, -2.0])


@pytest.mark.slow
def test_dp_value_agrees_with_a_monte_carlo_rollout_of_its_policy():
    """Min-cost policy, train mode, noise off: predicted vs realised episode cost on the NumPy vector env."""
    task = TaskConfig(mode="train", obs_noise_std=(0.0, 0.0))
    tables = build_tables(CSTRParams(), task, Resolution())
    pol = DPPolicy.from_solution(tables, dp.solve(tables, task, dp.objective("cost")))
    n = 400
    env = CSTRVectorEnv(n, task=task)
    _, info = env.reset(seed=3)
    st, k = info["state"], info["disturbance_step"]
    predicted = np.asarray(pol.evaluate(st[:, 0], st[:, 1], np.zeros(n), np.zeros(n))[3])
    C, alive = np.zeros(n), np.ones(n, bool)
    for t in range(task.horizon):
        a = np.asarray(pol.act(st[:, 0], st[:, 1], np.full(n, t), t > k))
        _, _, term, trunc, info = env.step(a[:, None])
        C += info["cost"] * alive
        alive &= ~(term | trunc)
        st = info["state"]
    assert C.mean() == pytest.approx(predicted.mean(), rel=0.05)


def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["oracle", "--lambdas", "1,-1", "--out", str(out)]) == 2
    assert "lambda must be finite and >= 0" in capsys.readouterr().err
    assert main(["oracle", "--set", "task.init_CA_range=[0.5,1.5]", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "init_CA_range" in err
    assert main(["oracle", "--set", "task.nonsense=1", "--out", str(out)]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert main(["oracle", "--rollouts", "-1", "--out", str(out)]) == 2
    assert "--rollouts" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_cli_cost_objective_writes_summary(tmp_path):
    out = tmp_path / "o"
    assert main(["oracle", "--objective", "cost", "--mode", "train", "--n-ca", "11", "--dT", "4",
                 "--n-actions", "5", "--rollouts", "0", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["grid"]["n_ca"] == 11 and s["resolution"] == {"n_ca": 11, "dT": 4.0, "dT_hot": 12.0, "n_actions": 5}
    # the CLI's number is the DP's minimum on that grid (dT_hot = 3 dT), and no policy costs less: the
    # reward-optimal one costs at least as much
    task = TaskConfig(mode="train")
    tables = build_tables(CSTRParams(), task, Resolution(n_ca=11, dT=4.0, dT_hot=12.0, n_actions=5))
    cost, reward = dp.solve(tables, task, dp.objective("cost")), dp.solve(tables, task, dp.objective("reward"))
    assert s["expected_cost"] == pytest.approx(cost.expected_cost, rel=1e-6)
    assert s["solutions"]["cost"]["expected_reward"] == pytest.approx(cost.expected_reward, rel=1e-6)
    assert 0 < cost.expected_cost <= reward.expected_cost
    assert (out / "policy_cost.npz").exists() and (out / "frontier.csv").exists()
    # the DP's value is what its policy gets: a Monte-Carlo rollout of the reward-optimal policy on the
    # NumPy vector env (noise off) from 200 drawn initial states against the DP's value at those states
    # (this policy ends every episode within a few steps: termination stops the all-negative reward;
    # the slow test below checks the cost-optimal policy over the whole horizon)
    noiseless = task.replace(obs_noise_std=(0.0, 0.0))
    pol = DPPolicy.from_solution(tables, reward)
    ev = jax.jit(pol.evaluate)
    n = 200
    env = CSTRVectorEnv(n, task=noiseless)
    _, info = env.reset(seed=3)
    st, k = info["state"], info["disturbance_step"]
    _, _, r_pred, c_pred = ev(st[:, 0], st[:, 1], np.zeros(n, np.int32), np.zeros(n, bool))
    R, C, alive = np.zeros(n), np.zeros(n), np.ones(n, bool)
    for t in range(task.horizon):
        a = np.asarray(ev(st[:, 0], st[:, 1], np.full(n, t, np.int32), np.asarray(t > k))[0])
        _, r, term, trunc, info = env.step(a[:, None])
        R, C = R + r * alive, C + info["cost"] * alive
        alive &= ~(term | trunc)
        st = info["state"]
        if not alive.any():
            break
    assert R.mean() == pytest.approx(float(np.mean(r_pred)), rel=0.02)
    assert C.mean() == pytest.approx(float(np.mean(c_pred)), rel=0.02)


@pytest.mark.slow
def test_dp_policies_are_controllers_of_the_protocol(tmp_path):
    """exotherm evaluate --oracle: the DP rows on the common scenarios; the true-state optimum beats PI
    in reward and the min-cost policy has the lowest cost."""
    from exotherm.experiments.evaluate import evaluate_runs
    from exotherm.experiments.oracle import run_oracle
    from fake_runs import make_study

    oracle = tmp_path / "oracle"
    run_oracle("lagrangian", "eval", oracle, lambdas=[1.0], resolution=COARSE, rollouts=0)
    runs = make_study(tmp_path / "runs", {"PPO": [0.3]})
    s = evaluate_runs([runs], episodes=6, oracle=oracle, progress=False)
    ep = s.episodes.groupby("algo")[["return", "cost"]].mean()
    assert {"DP-reward", "DP-cost", "DP-reward-obs", "PI"} <= set(ep.index)
    assert ep.loc["DP-reward", "return"] > ep.loc["PI", "return"]
    assert ep.loc["DP-cost", "cost"] <= ep["cost"].min() + 1e-6
    assert (runs / "DP-cost" / "eval" / "episodes.parquet").exists()


def test_viability_separates_a_cold_state_from_an_igniting_one():
    """From C_A = 1 at 365 K the reactor ignites in one sample whatever the action (no policy avoids T_hard);
    from C_A = 0.1 at 300 K it stays below T_hard whenever the jump comes; the windowed set contains the robust one."""
    from exotherm.oracle.viability import robust_viability, windowed_viability

    tables = build_tables(CSTRParams(), TaskConfig(mode="eval"), COARSE)
    v = robust_viability(tables)
    w0, _ = windowed_viability(tables)
    idx, w, _ = bilinear(tables.grid, np.array([0.1, 1.0]), np.array([300.0, 365.0]))
    robust, windowed = (v.w0[idx] * w).sum(-1), (w0[idx] * w).sum(-1)
    assert v.converged
    assert robust[0] > 0 > robust[1] and windowed[0] > 0 > windowed[1]
    assert np.all(w0 >= v.w0 - 1e-3)  # the jump at any step is at least as hard as the jump in the window
