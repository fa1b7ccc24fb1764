"""The filter (exotherm.safety.filter, the predictive safety filter) and its Gymnasium wrapper."""

import json
from pathlib import Path

import casadi  # noqa: F401  (a hard dependency: missing is an error, never a skip)
import gymnasium as gym
import numpy as np
import pytest

import exotherm  # noqa: F401  (registers the environment)
from exotherm.evaluation.controllers import pi_baseline_numpy
from exotherm.evaluation.protocol import rollout_python
from exotherm.evaluation.scenarios import eval_task, make_scenarios, pinned_scenarios
from exotherm.model.dynamics import coolant_temperature
from exotherm.model.params import CSTRParams
from exotherm.safety.filter import FilteredController, PredictiveSafetyFilter
from exotherm.safety.gym import SafetyFilter
from exotherm.safety.sets import jump_then_cool_peak, simulated_boundary
from exotherm.task.config import TaskConfig
from fake_controllers import ConstController, run_episode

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


def _frozen_dp_set() -> dict:
    """The DP's robust viability set on the default grid (tests/data, checked in test_evaluate_filter.py)."""
    d = json.loads((Path(__file__).parent / "data" / "dp_safe_set_default.json").read_text())
    return {"boundary": (d["ca"], d["T_max"]), "post_boundary": (d["ca"], d["T_max_after"])}


@pytest.mark.parametrize("episode, start, jump, steps", [
    (21, None, 68, 15),  # from the episode's start, 12 K above the robust set (inside the no-jump one)
    (84, (0.7909575700759888, 332.16448974609375), 0, 30),  # its state at step 66, just before the jump
])
def test_pi_filter_keeps_the_saveable_protocol_episodes_below_t_hard(episode, start, jump, steps):
    """Regression (PI+filter, eval seed 1234): the NLP converged to an ignited local optimum (its plan
    ran to ~470 K) while the rescue from full cooling stopped at max_iter and was dropped; the filter
    applied that plan's a_0 and the reactor ran away in a scenario the DP says is saveable by 39-55 K."""
    task = eval_task(TaskConfig(), steps)
    sc = make_scenarios(1234, episode + 1, eval_task(TaskConfig(), 300))
    k0 = 0 if start is None else 66
    ca0, T0 = (sc.ca0[episode], sc.T0[episode]) if start is None else start
    one = pinned_scenarios([ca0], [T0], [jump], sc.noise[episode, k0:k0 + steps + 1])
    f = FilteredController(pi_baseline_numpy(P, task), PredictiveSafetyFilter(P, task, **_frozen_dp_set()), "PI+filter")
    rows = rollout_python(f, one, P, task)
    assert rows["T"].max() <= task.hard_limit - 15.0, rows["T"].max()


def test_a_plan_that_needs_slack_is_checked_against_the_backup():
    """An NLP plan that needs slack (claims a violation is unavoidable) costs more on the env's
    integrator than the backup where the backup keeps the set: the backup is applied."""
    f = PredictiveSafetyFilter(P, TASK, horizon=10, backup_check=False, **_frozen_dp_set())
    f.reset()
    f.disturbance_seen = True
    x0 = np.array([0.69, 358.8])  # inside the no-jump set, 1.4 K below its boundary (episode 40, step 79)
    ignite = np.r_[-0.2, np.full(9, -0.8)]  # the ignited local optimum the NLP returned there
    cost_ignite, X = f.plan_cost(x0, ignite, 0.0, robust=False)
    cost_backup, Xb = f.plan_cost(x0, f.backup_plan(), 0.0, robust=False)
    assert X[1:, 1].max() > TASK.hard_limit and Xb[1:, 1].max() < TASK.soft_limit - f.margin
    assert cost_backup == pytest.approx(1.0) and cost_ignite > 1e3

    def solve(*_):  # an NLP that converges to the ignited plan, with slack
        f._plan_x, f._plan_u, f._plan_age = X, ignite, 0
        return True, np.ones(f.tr.w.numel()), "Solve_Succeeded"

    f._solve = solve
    a, rec = f.filter(x0, 0.0)
    assert a == -1.0 and rec["status"] == "backup_cooling" and rec["intervened"] and not rec["fallback"]
    assert f._w is None and np.array_equal(f._plan_u, f.backup_plan())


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


def test_the_measurement_box_plans_from_its_hot_reactant_rich_corner():
    """noise_sigmas = k: the filter acts at a measurement as the box-free filter acts at (C_A + k sigma_CA,
    T + k sigma_T), the corner with the most heat to come; the detector still reads the measurement."""
    ca, Tm = simulated_boundary(P, TASK)
    x = np.array([0.75, float(np.interp(0.75, ca, Tm)) - 2.0])  # inside the set; heating near its edge
    box = PredictiveSafetyFilter(P, TASK, horizon=10, noise_sigmas=3.0)
    plain = PredictiveSafetyFilter(P, TASK, horizon=10)
    corner = x + 3.0 * np.asarray(TASK.obs_noise_std)
    box.reset()
    plain.reset()
    a_box, _ = box.filter(x, 1.0)
    a_corner, _ = plain.filter(corner, 1.0)
    assert a_box == pytest.approx(a_corner, abs=1e-6)
    plain.reset()
    a_plain, _ = plain.filter(x, 1.0)
    assert a_box <= a_plain + 1e-9  # the box is never less cautious here
    from exotherm.model.integrators import adaptive_sample_scalar

    T1 = adaptive_sample_scalar(x[0], x[1], float(coolant_temperature(a_box, P)), box.dt, P, TASK.rtol, TASK.atol)[1]
    assert box._T_pred == pytest.approx(T1)  # the detector's prediction starts from the measurement itself
    with pytest.raises(ValueError, match="noise_sigmas"):
        PredictiveSafetyFilter(P, TASK, horizon=3, noise_sigmas=-1.0)
