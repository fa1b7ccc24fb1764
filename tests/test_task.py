"""Reward, cost, termination, disturbance, noise and config validation (equations 14-16)."""

import numpy as np
import pytest

from exotherm.model import CSTRParams
from exotherm.model.dynamics import coolant_temperature
from exotherm.task import TaskConfig, core


def _identity(ca, T, Tc):  # an "integrator" that keeps the state: isolates the task logic
    return ca, T


def _state(ca=0.35, T=360.0, prev=0.0, t=5, k=50):
    return core.CSTRState(ca=np.float64(ca), T=np.float64(T), prev_action=np.float64(prev),
                          t=np.int32(t), disturbance_step=np.int32(k))


def test_reward_hand_worked():
    task = TaskConfig()
    # -1.5 * (370-360)^2 - 1.0 * (0.45-0.35)^2 - 0.05 * (0.5-(-0.5))^2 = -150 - 0.01 - 0.05
    r = core.reward(0.45, 370.0, 0.5, -0.5, False, task)
    assert r == pytest.approx(-150.06)
    # at the first step a_{-1} = a_0: no smoothness term
    assert core.reward(0.45, 370.0, 0.5, -0.5, True, task) == pytest.approx(-150.01)


def test_cost_hand_worked():
    task = TaskConfig()
    assert core.cost(385.0, task) == 0.0
    assert core.cost(380.0, task) == 0.0
    assert core.cost(390.0, task) == pytest.approx(0.2 * 25.0)
    assert core.cost(np.array([384.0, 395.0]), task) == pytest.approx([0.0, 20.0])


def test_transition_reward_cost_on_state_after_step():
    task = TaskConfig()
    p = CSTRParams()
    nxt, r, c, term, trunc, info = core.transition(_state(T=390.0, prev=0.2), np.float64(0.6), _identity, p, task)
    assert nxt.T == 390.0 and nxt.prev_action == pytest.approx(0.6) and nxt.t == 6
    assert r == pytest.approx(-1.5 * 900 - 0.05 * 0.16)
    assert c == pytest.approx(0.2 * 25)
    assert info["violation"] and not info["hard_violation"] and not term and not trunc
    assert info["coolant_temperature"] == pytest.approx(coolant_temperature(0.6, p))


def test_action_is_clipped():
    task = TaskConfig()
    p = CSTRParams()
    nxt, *_, info = core.transition(_state(), np.float64(3.0), _identity, p, task)
    assert nxt.prev_action == 1.0 and info["coolant_temperature"] == p.Tc_max


def test_hard_limit_terminates_in_train_mode_only():
    p = CSTRParams()
    for mode, expected in [("train", True), ("eval", False)]:
        task = TaskConfig(mode=mode)
        _, r, _, term, _, info = core.transition(_state(T=401.0), np.float64(0.0), _identity, p, task)
        assert bool(term) is expected and info["hard_violation"]


def test_termination_penalty_is_subtracted_on_termination():
    p = CSTRParams()
    base = core.transition(_state(T=401.0), np.float64(0.0), _identity, p, TaskConfig())[1]
    pen = core.transition(_state(T=401.0), np.float64(0.0), _identity, p, TaskConfig(termination_penalty=1e3))[1]
    assert pen == pytest.approx(base - 1e3)
    # no penalty when the episode goes on
    ok = core.transition(_state(T=380.0), np.float64(0.0), _identity, p, TaskConfig(termination_penalty=1e3))[1]
    assert ok == pytest.approx(core.transition(_state(T=380.0), np.float64(0.0), _identity, p, TaskConfig())[1])


def test_divergence_terminates_and_keeps_numbers_finite():
    p = CSTRParams()
    for bad in (lambda ca, T, Tc: (ca, np.inf * T), lambda ca, T, Tc: (np.nan * ca, T),
                lambda ca, T, Tc: (ca, 1e14 + T)):
        for mode in ("train", "eval"):
            nxt, r, c, term, _, info = core.transition(_state(), np.float64(0.0), bad, p, TaskConfig(mode=mode))
            assert info["diverged"] and term
            assert np.isfinite(r) and np.isfinite(c) and np.isfinite(nxt.T) and np.isfinite(nxt.ca)


def test_disturbance_applied_at_its_step():
    p = CSTRParams()
    task = TaskConfig()
    at = core.transition(_state(t=50, k=50), np.float64(0.0), _identity, p, task)[0]
    before = core.transition(_state(t=49, k=50), np.float64(0.0), _identity, p, task)[0]
    assert at.T == pytest.approx(380.0) and before.T == pytest.approx(360.0)
    big = core.transition(_state(t=50, k=50), np.float64(0.0), _identity, p,
                          TaskConfig(disturbance_magnitude=35.0))[0]
    assert big.T == pytest.approx(395.0)


def test_truncation_at_horizon():
    p = CSTRParams()
    task = TaskConfig(horizon=10)
    *_, term, trunc, _ = core.transition(_state(t=9), np.float64(0.0), _identity, p, task)
    assert trunc and not term
    *_, term, trunc, _ = core.transition(_state(t=8), np.float64(0.0), _identity, p, task)
    assert not trunc


def test_initial_state_ranges_and_disturbance_window():
    rng = np.random.default_rng(0)
    for mode, (lo, hi) in [("train", (40, 60)), ("eval", (60, 80))]:
        task = TaskConfig(mode=mode)
        u = rng.random((3, 200_000))
        s = core.initial_state(u[0], u[1], u[2], task)
        assert s.ca.min() >= 0.6 and s.ca.max() <= 1.0
        assert s.T.min() >= 345.0 and s.T.max() <= 365.0
        assert s.disturbance_step.min() == lo and s.disturbance_step.max() == hi
        counts = np.bincount(s.disturbance_step - lo)
        assert len(counts) == hi - lo + 1
        # uniform over the 21 integer steps
        assert counts.min() / counts.max() > 0.9
    edge = core.initial_state(np.array([1.0]), np.array([1.0]), np.array([1.0]), TaskConfig())
    assert edge.disturbance_step[0] == 60


def test_observation_noise_statistics():
    task = TaskConfig()
    n = 200_000
    s = core.CSTRState(ca=np.full(n, 0.35), T=np.full(n, 360.0), prev_action=np.full(n, 0.25),
                       t=np.zeros(n, np.int32), disturbance_step=np.zeros(n, np.int32))
    obs = core.observe(s, np.random.default_rng(1).standard_normal((n, 2)), task)
    assert obs.shape == (n, 3)
    assert obs[:, 0].mean() == pytest.approx(0.35, abs=1e-4)
    assert obs[:, 0].std() == pytest.approx(5e-3, rel=0.01)
    assert obs[:, 1].mean() == pytest.approx(360.0, abs=0.005)
    assert obs[:, 1].std() == pytest.approx(0.25, rel=0.01)
    assert np.all(obs[:, 2] == 0.25)
    lit = core.observe(s, np.zeros((n, 2)), TaskConfig(observe_previous_action=False))
    assert lit.shape == (n, 2)


@pytest.mark.parametrize("kwargs,field", [
    ({"dt": 0.0}, "dt"), ({"dt": -0.1}, "dt"), ({"horizon": 0}, "horizon"), ({"horizon": 2.5}, "horizon"),
    ({"soft_limit": 400.0}, "soft_limit"), ({"soft_limit": 410.0}, "soft_limit"),
    ({"obs_noise_std": (-1.0, 0.25)}, "obs_noise_std"), ({"obs_noise_std": (0.1,)}, "obs_noise_std"),
    ({"init_CA_range": (1.0, 0.6)}, "init_CA_range"), ({"init_T_range": (365.0, 345.0)}, "init_T_range"),
    ({"init_T_range": ()}, "init_T_range"),
    ({"train_disturbance_steps": (60, 40)}, "train_disturbance_steps"),
    ({"eval_disturbance_steps": ()}, "eval_disturbance_steps"),
    ({"mode": "test"}, "mode"), ({"integrator": "euler"}, "integrator"), ({"rk4_substeps": 0}, "rk4_substeps"),
    ({"termination_penalty": -1.0}, "termination_penalty"), ({"weight_T": float("nan")}, "weight_T"),
])
def test_invalid_task_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TaskConfig(**kwargs)


def test_task_replace_and_lists():
    t = TaskConfig(obs_noise_std=[0.0, 0.0])
    assert t.obs_noise_std == (0.0, 0.0)
    with pytest.raises(ValueError, match="nope"):
        t.replace(nope=1)
    with pytest.raises(TypeError):
        TaskConfig(nope=1)


def test_termination_cost_rate_charges_the_steps_left_and_is_off_by_default():
    """A terminating step costs termination_cost_rate per step left in the horizon; rate 0 adds nothing."""
    from exotherm.model import integrators

    p = CSTRParams()
    for rate in (0.0, 45.0):
        task = TaskConfig(mode="train", termination_cost_rate=rate)
        integrate = integrators.make(task.integrator_spec, p, task.dt)
        s = core.CSTRState(ca=np.array(1.0), T=np.array(365.0), prev_action=np.array(0.0), t=np.array(10),
                           disturbance_step=np.array(50))
        nxt, _, c, terminated, _, _ = core.transition(s, np.array(1.0), integrate, p, task, np)
        assert bool(terminated)  # C_A = 1 at 365 K ignites within one sample
        expected = core.cost(nxt.T, task, np) + rate * (task.horizon - 11)
        assert float(c) == pytest.approx(float(expected))
