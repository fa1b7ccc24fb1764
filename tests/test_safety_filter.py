"""Predictive safety filter (exotherm.control.safety_filter) and its Gymnasium wrapper."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("casadi")

import exotherm  # noqa: E402,F401  (registers the environment)
from exotherm.control.safety_filter import (  # noqa: E402
    FilteredController,
    PredictiveSafetyFilter,
    jump_then_cool_peak,
    simulated_boundary,
)
from exotherm.envs import SafetyFilter  # noqa: E402
from exotherm.model.dynamics import coolant_temperature  # noqa: E402
from exotherm.model.params import CSTRParams  # noqa: E402
from exotherm.task.config import TaskConfig
from fake_controllers import ConstController, run_episode  # noqa: E402

P = CSTRParams()
TASK = TaskConfig(mode="eval")


def test_simulated_boundary_is_the_jump_then_cool_limit_and_monotone():
    ca, Tm = simulated_boundary(P, TASK)
    inner = (Tm > 250.0 + 1e-6) & (Tm < TASK.hard_limit - TASK.disturbance_magnitude - 1e-3)
    assert inner.sum() >= 10
    c = ca[inner]
    below = jump_then_cool_peak(c, Tm[inner] - 0.05, P, TASK, 60)
    above = jump_then_cool_peak(c, Tm[inner] + 0.05, P, TASK, 60)
    assert np.all(below <= TASK.hard_limit) and np.all(above > TASK.hard_limit)
    for d in (2.0, 10.0, 30.0):  # safety is monotone in T below the boundary
        assert np.all(jump_then_cool_peak(c, Tm[inner] - d, P, TASK, 60) <= TASK.hard_limit)
    # the steady states at 350-365 K lie outside the robust set, 330 K inside (docs/model.md)
    from exotherm.model.dynamics import steady_state

    for T, inside in ((330.0, True), (350.0, False), (360.0, False), (365.0, False)):
        ca_ss, _ = steady_state(T, P)
        assert (T <= np.interp(ca_ss, ca, Tm)) == inside
    # the nominal (no-jump) boundary lies above the robust one
    ca0, Tm0 = simulated_boundary(P, TASK, magnitude=0.0)
    assert np.all(Tm0 >= Tm - 1e-6)


@pytest.mark.parametrize("backup_check", [True, False])
def test_safe_action_is_left_untouched(backup_check):
    """Through the backup check and through the NLP alone (whose optimum must then be a_RL)."""
    f = PredictiveSafetyFilter(P, TASK, horizon=10, backup_check=backup_check)
    f.reset()
    for a_rl in (0.0, -1.0, 0.3, -0.4):
        a, rec = f.filter([0.5, 320.0, 0.0], a_rl)
        assert a == a_rl and rec["intervened"] is False and rec["delta"] == 0.0 and not rec["fallback"]
        assert rec["status"] == ("backup_ok" if backup_check else "Solve_Succeeded")
    assert f.frecord.intervened == [False] * 4


def test_unsafe_action_is_corrected():
    ca, Tm = simulated_boundary(P, TASK)
    x = [0.75, float(np.interp(0.75, ca, Tm)) - 1.0]  # just inside the robust set: heating would leave it
    f = PredictiveSafetyFilter(P, TASK, horizon=10)
    f.reset()
    a, rec = f.filter(x, 1.0)
    assert f._backup_check(np.asarray(x), 1.0, True) == (None, None)  # the check refuses it too
    assert rec["intervened"] and a < 0.5 and rec["delta"] == pytest.approx(1.0 - a)
    assert rec["status"] == "Solve_Succeeded"


@pytest.mark.slow
def test_filter_keeps_always_heating_policy_below_hard_limit_where_avoidable():
    """a = +1 always, filtered: every scenario that full cooling keeps below T_hard (jump included)
    stays below T_hard; without the filter the same policy runs away in all of them."""
    task = TASK.replace(horizon=45, eval_disturbance_steps=(20, 30))
    rng = np.random.default_rng(3)
    scen = [(0.6, 345.0, 20), (0.8, 350.0, 25), (0.7, 360.0, 30), (1.0, 345.0, 22), (0.95, 362.0, 24)]
    f = PredictiveSafetyFilter(P, task, horizon=15)
    avoidable = 0
    for ca0, T0, k in scen:
        noise = rng.standard_normal((task.horizon + 1, 2))
        cool = run_episode(ConstController(-1.0), ca0, T0, k, noise, P, task)
        if cool["T"].max() > task.hard_limit:
            continue  # not avoidable by full cooling: no claim
        avoidable += 1
        heat = run_episode(ConstController(1.0), ca0, T0, k, noise, P, task)
        assert heat["T"].max() > task.hard_limit
        filt = run_episode(FilteredController(ConstController(1.0), f), ca0, T0, k, noise, P, task)
        assert filt["T"].max() <= task.hard_limit, (ca0, T0, k, filt["T"].max())
        assert f.disturbance_seen  # the jump was recognised
    assert avoidable >= 3
    assert f.record.n_fallbacks <= 5


def test_solver_failure_falls_back_to_cooling_and_is_counted():
    f = PredictiveSafetyFilter(P, TASK, horizon=5, max_iter=0)
    f.reset()
    a, rec = f.filter([0.5, 340.0, 0.0], 1.0)
    assert a == -1.0 and rec["fallback"] and rec["intervened"] and f.record.n_fallbacks == 1


def test_gymnasium_wrapper_reports_and_applies_the_filtered_action():
    env = SafetyFilter(gym.make("exotherm/UnstableCSTR-v0", mode="eval"), filter_boundary="simulated", horizon=10)
    obs, _ = env.reset(seed=0, options={"initial_state": (0.5, 330.0), "disturbance_step": 70})
    _, _, _, _, info = env.step([-0.2])
    assert info["filter"]["intervened"] is False
    assert info["coolant_temperature"] == pytest.approx(float(coolant_temperature(-0.2, P)))
    env.reset(seed=1, options={"initial_state": (0.75, 338.0), "disturbance_step": 70})
    _, _, _, _, info = env.step(np.array([1.0], np.float32))
    rec = info["filter"]
    assert set(rec) >= {"intervened", "a_rl", "a", "delta", "status", "fallback", "disturbance_seen"}
    assert rec["intervened"] and info["coolant_temperature"] == pytest.approx(float(coolant_temperature(rec["a"], P)))
    with pytest.raises(ValueError):
        env.step([float("nan")])


def test_bad_parameters_raise_one_line_value_errors():
    good = simulated_boundary(P, TASK)
    cases = [dict(boundary=([0.0, 1.0], [300.0])), dict(boundary=([1.0, 0.0], [300.0, 300.0])),
             dict(boundary=([0.0, 1.0], [300.0, float("nan")])), dict(boundary="nope"), dict(margin=-1.0),
             dict(set_weight=0.0), dict(horizon=0), dict(detect_disturbance=1), dict(cooling_reserve=-0.1),
             dict(post_boundary=([0.0], [300.0]))]
    for kw in cases:
        kw.setdefault("boundary", good)
        with pytest.raises(ValueError) as e:
            PredictiveSafetyFilter(P, TASK, **kw)
        assert "\n" not in str(e.value) and str(e.value)
    with pytest.raises(ValueError, match="n_grid"):
        simulated_boundary(P, TASK, n_grid=1)
    f = PredictiveSafetyFilter(P, TASK, horizon=3, boundary=good)
    with pytest.raises(ValueError, match="a_rl"):
        f.filter([0.5, 330.0, 0.0], float("inf"))
    with pytest.raises(ValueError, match="either"):
        SafetyFilter(gym.make("exotherm/UnstableCSTR-v0"), safety_filter=f, horizon=3)
