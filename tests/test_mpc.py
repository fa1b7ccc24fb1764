"""NMPC (exotherm.control.mpc): prediction vs the env, feasible plans, fallback, oracle, validation."""

import functools

import casadi  # noqa: F401  (a hard dependency: missing is an error, never a skip)
import numpy as np
import pytest

from exotherm.control.mpc import NMPC, OracleNMPC
from exotherm.control.pid import PIController
from exotherm.model.dynamics import coolant_temperature, steady_state
from exotherm.model.integrators import adaptive_sample_scalar
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig
from fake_controllers import ConstController, as_controller, run_episode

P = CSTRParams()
TASK = TaskConfig(mode="eval")
PRED_LIMIT_T = 420.0  # K: the prediction bound holds where a sample starts and ends below this


class _PI:
    observes_true_state = False

    def __init__(self, params=P, task=TASK):
        self.pi = PIController.tuned(params, task.setpoint_T, task.dt)

    def reset(self, *_, **__):
        self.integral = 0.0

    def act(self, obs):
        a, self.integral = self.pi.act(float(obs[1]), self.integral)
        return float(a)


def _episode_states(n_steps=120):
    """(C_A, T before the step incl. the jump, a) of episodes: PI, full cooling and random actions."""
    task = TASK.replace(horizon=n_steps, eval_disturbance_steps=(40, 60))
    rng = np.random.default_rng(0)
    out = []
    for i, ctrl in enumerate([_PI(), ConstController(-1.0), _PI(), ConstController(-0.3)]):
        ca0, T0 = rng.uniform(0.6, 1.0), rng.uniform(345, 365)
        k = int(rng.integers(40, 61))
        noise = rng.standard_normal((n_steps + 1, 2))
        rows = run_episode(ctrl, ca0, T0, k, noise, P, task)
        ca_prev = np.r_[ca0, rows["C_A"][:-1]]
        T_prev = np.r_[T0, rows["T"][:-1]] + np.where(np.arange(n_steps) == k, task.disturbance_magnitude, 0.0)
        a = rows["action"]
        if i == 3:  # a random-action variant of the same scenario family
            a = rng.uniform(-1, 1, n_steps)
        out.append(np.c_[ca_prev, T_prev, a])
    return np.concatenate(out)


@functools.lru_cache(maxsize=1)
def _states_and_ref():
    S = _episode_states()
    ref = np.array([adaptive_sample_scalar(c, T, float(coolant_temperature(a, P)), TASK.dt, P, TASK.rtol, TASK.atol)[:2]
                    for c, T, a in S])
    keep = (S[:, 1] < PRED_LIMIT_T) & (ref[:, 1] < PRED_LIMIT_T)
    return S[keep], ref[keep]


@pytest.mark.parametrize("kw", [{}, {"integrator": "rodas4", "substeps": 8}])
def test_one_step_prediction_matches_env(kw):
    S, ref = _states_and_ref()
    assert len(S) > 300
    m = NMPC(P, TASK, horizon=2, **kw)
    pred = np.array([m.predict(s[:2], s[2]) for s in S])
    assert np.max(np.abs(pred[:, 1] - ref[:, 1])) <= 0.05
    assert np.max(np.abs(pred[:, 0] - ref[:, 0])) <= 1e-3
    # the jump inside the prediction (the oracle's): T + 20 K at the start of the sample
    x = np.array([0.5, 345.0])
    ca1, T1, _ = adaptive_sample_scalar(x[0], x[1] + 20.0, float(coolant_temperature(-0.5, P)), TASK.dt, P, 1e-7, 1e-7)
    assert abs(m.predict(x, -0.5, jump=20.0)[1] - T1) <= 0.05


def test_prediction_check_discriminates():
    """A first-order collocation (implicit Euler, one element) misses the 0.05 K bound: the test can fail."""
    S, ref = _states_and_ref()
    m = NMPC(P, TASK, horizon=2, degree=1, elements=1)
    pred = np.array([m.predict(s[:2], s[2]) for s in S[::5]])
    assert np.max(np.abs(pred[:, 1] - ref[::5, 1])) > 0.05


def test_solve_on_known_state_returns_feasible_plan():
    ca_ss, _ = steady_state(360.0, P)
    m = NMPC(P, TASK, horizon=10)
    m.reset()
    a = m.act([ca_ss, 362.0, 0.0])
    assert m.record.status == ["Solve_Succeeded"] and m.record.n_fallbacks == 0
    X, U = m.last_plan()
    assert X.shape == (11, 2) and U.shape == (10,) and a == pytest.approx(U[0])
    assert np.all(U >= -1.0) and np.all(U <= 1.0) and np.all(U[1:] >= -1.0 + m.cooling_reserve - 1e-9)
    # the plan is the model's trajectory: replay its actions through the env's integrator
    ca, T = ca_ss, 362.0
    for k in range(10):
        ca, T, _ = adaptive_sample_scalar(ca, T, float(coolant_temperature(U[k], P)), TASK.dt, P, 1e-7, 1e-7)
        assert abs(T - X[k + 1, 1]) < 0.05 and abs(ca - X[k + 1, 0]) < 1e-3
    assert np.all(X[1:, 1] <= TASK.soft_limit)
    assert abs(X[-1, 1] - 360.0) < 1.0  # it heads for the setpoint


def test_solver_failure_falls_back_and_is_counted():
    m = NMPC(P, TASK, horizon=5, max_iter=0)
    m.reset()
    for _ in range(3):
        assert m.act([0.5, 355.0, 0.0]) == -1.0  # no plan to follow: full cooling
    assert m.record.n_fallbacks == 3 and all(s == "Maximum_Iterations_Exceeded" for s in m.record.status)
    # after a successful solve, a failure follows the plan's continuation while the state agrees with it
    ok = NMPC(P, TASK, horizon=8)
    ok.reset()
    ca_ss, _ = steady_state(360.0, P)
    ok.act([ca_ss, 361.0, 0.0])
    X, U = ok.last_plan()

    def broken(*_a, **_k):
        raise RuntimeError("injected NaN in the NLP")

    ok._nlp = lambda *a: {"ok": False, "status": "error: injected", "iters": -1}
    ok.solver = broken
    a = ok.act([X[1, 0], X[1, 1], U[0]])
    assert a == pytest.approx(U[1]) and ok.record.n_fallbacks == 1 and ok.record.status[-1] == "error: injected"
    assert ok.act([X[2, 0], X[2, 1] + 30.0, a]) == -1.0  # the plan was overtaken: full cooling


def test_nan_in_nlp_is_a_counted_failure_not_a_crash():
    m = NMPC(P, TASK, horizon=5)
    m.reset()
    m.tr.lbw[0] = np.nan  # an invalid bound: CasADi/IPOPT refuses the problem
    a = m.act([0.5, 350.0, 0.0])
    assert a == -1.0 and m.record.n_fallbacks == 1


def test_oracle_precools_for_the_jump_nominal_cannot():
    """From the steady state at 360 K the jump crosses T_hard under any action taken after it;
    the oracle, which knows the step, cools beforehand and stays below T_hard."""
    task = TASK.replace(horizon=30, eval_disturbance_steps=(20, 20), obs_noise_std=(0.0, 0.0))
    ca_ss, _ = steady_state(360.0, P)
    noise = np.zeros((31, 2))
    nominal = run_episode(NMPC(P, task, horizon=15), ca_ss, 360.0, 20, noise, P, task)
    oracle = run_episode(OracleNMPC(P, task, horizon=15), ca_ss, 360.0, 20, noise, P, task)
    assert nominal["T"].max() > task.hard_limit
    assert oracle["T"].max() <= task.hard_limit
    assert np.all(np.abs(nominal["T"][:19] - 360.0) < 1.0)  # nominal tracks until the jump


def test_nmpc_beats_pi_on_eval_scenarios():
    from exotherm.evaluation.protocol import rollout
    from exotherm.evaluation.scenarios import make_scenarios

    task = TASK.replace(horizon=120)
    sc = make_scenarios(1234, 3, task)
    m = NMPC(P, task)
    rows_m = rollout(as_controller(m, "NMPC"), sc, P, task)
    rows_p = rollout(as_controller(_PI(), "PI"), sc, P, task)
    assert rows_m["reward"].shape == (3, 120)
    assert rows_m["reward"].sum() > rows_p["reward"].sum()
    assert m.record.n_fallbacks <= 3
    assert rows_m["info_fallback"].sum() == m.record.n_fallbacks  # the per-step record of the rollout


def test_bad_parameters_raise_one_line_value_errors():
    cases = [dict(horizon=0), dict(horizon=2.5), dict(integrator="euler"), dict(solver="snopt"), dict(dt=-0.05),
             dict(soft_weight=-1.0), dict(hard_weight=float("nan")), dict(cooling_reserve=2.0), dict(degree=0),
             dict(max_iter=-1), dict(rescue="yes"), dict(tol=0.0)]
    for kw in cases:
        with pytest.raises(ValueError) as e:
            NMPC(P, TASK, **kw)
        assert "\n" not in str(e.value) and str(e.value)
    with pytest.raises(ValueError, match="params"):
        NMPC(TASK)
    m = NMPC(P, TASK, horizon=3)
    with pytest.raises(ValueError, match="obs"):
        m.act([0.5, float("nan")])
    with pytest.raises(ValueError, match="disturbance_step"):
        OracleNMPC(P, TASK, horizon=3).reset()


@pytest.mark.slow
def test_python_rollout_two_workers_match_one():
    """The protocol's Python rollout over forked workers gives the rows of one process (NMPC and filter)."""
    from exotherm.evaluation.protocol import rollout_python
    from exotherm.evaluation.scenarios import pinned_scenarios
    from exotherm.safety.filter import FilteredController, PredictiveSafetyFilter
    from exotherm.safety.sets import simulated_boundary

    task = TASK.replace(horizon=15)
    rng = np.random.default_rng(5)
    sc = pinned_scenarios([0.7, 0.9, 0.8], [350.0, 346.0, 355.0], [5, 7, 9], rng.standard_normal((3, 16, 2)))
    nmpc = as_controller(NMPC(P, task, horizon=5), "NMPC")
    sets = {"boundary": simulated_boundary(P, task), "post_boundary": simulated_boundary(P, task, magnitude=0.0)}
    filt = FilteredController(ConstController(1.0), PredictiveSafetyFilter(P, task, horizon=5, **sets))
    for ctrl in (nmpc, filt):
        one = rollout_python(ctrl, sc, P, task, workers=1)
        two = rollout_python(ctrl, sc, P, task, workers=2)
        assert one["T"].shape == (3, 15) and np.all(one["valid"]) and set(one) == set(two)
        for key in one:
            np.testing.assert_array_equal(one[key], two[key], err_msg=key)
    assert one["info_intervened"].sum() > 0  # the always-heating proposal was corrected
    with pytest.raises(ValueError, match="workers"):
        rollout_python(nmpc, sc, P, task, workers=0)
