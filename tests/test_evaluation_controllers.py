"""The controller protocol of exotherm.evaluation: Python controllers (NumPy rollout), oracle
controllers (the true state), and one set of metrics for every kind, on the same scenarios."""

from __future__ import annotations

import numpy as np
import pytest

from exotherm.evaluation import controllers, protocol, scenarios
from exotherm.model.params import CSTRParams
from exotherm.rundir import policy_file
from exotherm.task.config import TaskConfig
from fake_runs import make_run

TASK = scenarios.eval_task(TaskConfig(), horizon=120)
MODEL = CSTRParams()


def test_numpy_rollout_is_the_gymnasium_env_fed_the_same_noise():
    """A Python controller (PI, NumPy) rolled out by the protocol equals the Gymnasium env step for step."""
    from exotherm.envs.cstr_env import UnstableCSTREnv

    scen = scenarios.make_scenarios(5, 3, TASK)
    rows = protocol.rollout(controllers.pi_baseline_numpy(MODEL, TASK), scen, MODEL, TASK)
    env = UnstableCSTREnv(task=TASK.replace(obs_noise_std=(0.0, 0.0)))
    pi = controllers.pi_baseline_numpy(MODEL, TASK)
    s_ca, s_T = TASK.obs_noise_std
    for i in range(3):
        env.reset(seed=0, options={"initial_state": (scen.ca0[i], scen.T0[i]),
                                   "disturbance_step": int(scen.disturbance_step[i])})
        pi.reset(i, scen)
        obs = np.array([scen.ca0[i] + s_ca * scen.noise[i, 0, 0], scen.T0[i] + s_T * scen.noise[i, 0, 1]], np.float32)
        Ts, rs = [], []
        for k in range(TASK.horizon):
            _, r, _, _, info = env.step(pi.act(obs))
            Ts.append(info["state"][1])
            rs.append(r)
            ca, T = info["state"]
            obs = np.array([ca + s_ca * scen.noise[i, k + 1, 0], T + s_T * scen.noise[i, k + 1, 1]], np.float32)
        np.testing.assert_allclose(rows["T"][i], Ts, rtol=1e-12)
        np.testing.assert_allclose(rows["reward"][i], rs, rtol=1e-12)


def test_jax_and_python_controllers_share_scenarios_and_metrics():
    """PI as a JAX controller and as a Python object: the same episodes, the same metric columns, close values."""
    scen = scenarios.make_scenarios(2, 4, TASK)
    m_jax = protocol.rows_metrics(protocol.rollout(controllers.pi_baseline(MODEL, TASK), scen, MODEL, TASK),
                                  scen, TASK)
    m_np = protocol.rows_metrics(protocol.rollout(controllers.pi_baseline_numpy(MODEL, TASK), scen, MODEL, TASK),
                                 scen, TASK)
    assert list(m_jax) == list(m_np) == list(protocol.METRIC_COLUMNS)
    np.testing.assert_allclose(m_np["return"], m_jax["return"], rtol=2e-3)  # float64 NumPy vs float32 JAX
    np.testing.assert_allclose(m_np["max_T"], m_jax["max_T"], atol=0.05)
    np.testing.assert_array_equal(m_np["length"], m_jax["length"])


def test_a_trained_policy_as_jax_or_numpy_controller(tmp_path):
    run = make_run(tmp_path, "PPO", 0, gain=0.5)
    task = TASK.replace(observe_previous_action=True)
    scen = scenarios.make_scenarios(3, 3, task)
    jp = policy_file.load_jax_policy(run)
    r_jax = protocol.rollout(controllers.from_apply("PPO", jp.apply, jp.params), scen, MODEL, task)
    r_np = protocol.rollout(controllers.from_numpy_policy("PPO", policy_file.load_policy(run)), scen, MODEL, task)
    np.testing.assert_allclose(r_np["T"], r_jax["T"], atol=0.05)


class _Recorder:
    """An oracle: records what it is shown and holds full cooling."""

    name = "oracle"
    observes = controllers.OBSERVES_STATE

    def __init__(self):
        self.seen: list[list[np.ndarray]] = []

    def reset(self, episode, scen):
        self.seen.append([])

    def act(self, obs):
        self.seen[-1].append(np.array(obs))
        return -1.0


def test_an_oracle_sees_the_true_state_time_and_disturbance_flag():
    scen = scenarios.make_scenarios(4, 2, TASK)
    rec = _Recorder()
    rows = protocol.rollout(rec, scen, MODEL, TASK)
    for i, seen in enumerate(rec.seen):
        seen = np.stack(seen)
        assert seen.shape == (TASK.horizon, 4)
        np.testing.assert_allclose(seen[0, :2], [scen.ca0[i], scen.T0[i]], rtol=1e-6)  # no noise
        np.testing.assert_allclose(seen[1:, 1], rows["T"][i, :-1], rtol=1e-6)
        np.testing.assert_array_equal(seen[:, 2], np.arange(TASK.horizon))
        k = int(scen.disturbance_step[i])
        np.testing.assert_array_equal(seen[:, 3], (np.arange(TASK.horizon) > k).astype(np.float32))


def test_a_jax_oracle_sees_the_same_as_a_python_one():
    """A state-feedback law on the true T, as a JAX controller and as a Python object: the same trajectory."""
    import jax.numpy as jnp

    def law(obs_batch):
        return jnp.clip(-0.2 * (obs_batch[:, 1:2] - 360.0) - 0.5 * obs_batch[:, 3:4], -1.0, 1.0)

    class Law:
        name, observes = "law", controllers.OBSERVES_STATE

        def reset(self, episode, scen):
            pass

        def act(self, obs):
            return np.clip(-0.2 * (obs[1] - 360.0) - 0.5 * obs[3], -1.0, 1.0)

    scen = scenarios.make_scenarios(6, 3, TASK)
    r_jax = protocol.rollout(controllers.from_act("law", law, observes=controllers.OBSERVES_STATE), scen, MODEL, TASK)
    r_np = protocol.rollout(Law(), scen, MODEL, TASK)
    np.testing.assert_allclose(r_np["T"], r_jax["T"], atol=0.05)
    np.testing.assert_allclose(r_np["action"], r_jax["action"], atol=0.02)


def test_bad_controllers_are_refused():
    scen = scenarios.make_scenarios(0, 1, TASK)
    with pytest.raises(TypeError, match="not a controller"):
        protocol.rollout(object(), scen, MODEL, TASK)
    with pytest.raises(ValueError, match="observes"):
        controllers.from_act("x", lambda o: o[:, :1], observes="future")


def test_a_python_controller_is_evaluated_and_reported_beside_the_runs(tmp_path):
    """evaluate_controller writes <folder>/eval/ like the PI baseline's: the study pairs it with the runs."""
    from exotherm.experiments.evaluate import evaluate_controller, evaluate_runs
    from exotherm.reports.study import load_study
    from fake_runs import make_study

    root = make_study(tmp_path / "study", {"PPO": [0.3]})
    evaluate_runs([root], episodes=3, eval_seed=5, progress=False)

    class HoldCooling:
        name, observes = "Hold", controllers.OBSERVES_STATE

        def reset(self, episode, scen):
            pass

        def act(self, obs):
            return -1.0

    eps = evaluate_controller(root / "Hold", HoldCooling(), MODEL, TaskConfig(observe_previous_action=True),
                              episodes=3, eval_seed=5)
    assert list(eps.algo.unique()) == ["Hold"] and len(eps) == 3
    study = load_study(root)
    assert set(study.eval_algos) == {"PPO", "PI", "Hold"} and study.is_baseline("Hold")
    hold = study.episodes[study.episodes.algo == "Hold"]
    ppo = study.episodes[study.episodes.algo == "PPO"]
    assert hold.C_A0.tolist() == ppo.C_A0.tolist()  # the same scenarios, episode by episode
