"""The predictive filter on the window-aware set S_t (safety/filter.py with window_boundary, issue 19)."""

from __future__ import annotations

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.evaluation.avoidable import scenario_margins
from exotherm.evaluation.protocol import rollout_python
from exotherm.evaluation.scenarios import pinned_scenarios
from exotherm.model.dynamics import action_from_coolant, steady_state
from exotherm.model.params import CSTRParams
from exotherm.oracle import robust_set as rs
from exotherm.oracle.grid import Resolution
from exotherm.safety import DEFAULT_SAFE_SET, SAFE_SETS
from exotherm.safety.filter import (
    CAPPED_MAX_ITER,
    WINDOWED_MARGIN,
    FilteredController,
    make_safety_filter,
)
from exotherm.safety.gym import SafetyFilter
from exotherm.safety.sets import resolve_safe_set
from exotherm.safety.shield import Shield, ShieldState
from exotherm.task.config import TaskConfig
from fake_controllers import ConstController, as_controller

P = CSTRParams()
COARSE = Resolution(n_ca=11, dT=4.0, dT_hot=10.0, n_actions=9)  # seconds to build
TASK = TaskConfig(mode="eval", horizon=60, eval_disturbance_steps=(20, 30))


@pytest.fixture(autouse=True)
def _no_disk(monkeypatch):
    monkeypatch.setenv(rs.CACHE_ENV, "0")


def test_the_filter_counts_the_episodes_steps_and_frees_the_setpoint_before_the_window():
    """At the 360 K steady state the jump would cross T_hard (outside the time-blind set): the robust filter
    cools it at once; the windowed one leaves the steady-state action untouched while the window is far,
    and not once it is near; reset starts the clock again."""
    ca, Tc = steady_state(360.0, P)
    a_ss = float(action_from_coolant(Tc, P))
    obs = np.array([ca, 360.0, a_ss])
    w = make_safety_filter(P, TASK, resolution=COARSE, horizon=5)  # the default: windowed
    r = make_safety_filter(P, TASK, resolution=COARSE, horizon=5, safe_set="robust")
    assert w.windowed and w.window == (20, 30) and not r.windowed
    assert w.margin == WINDOWED_MARGIN == 2.0 and r.margin == 1.0  # the time-blind filter as it was
    assert w.T_max_t.shape == (32, w.win_ca_grid.size)
    a, rec = w.filter(obs, a_ss)
    assert a == a_ss and not rec["intervened"] and w._t == 1
    a, rec = r.filter(obs, a_ss)
    assert rec["intervened"] and a < a_ss
    w._t = 19  # one step before the window: the jump may come at the next node
    a, rec = w.filter(obs, a_ss)
    assert rec["intervened"] and a < a_ss and w._t == 20
    w.reset()
    assert w._t == 0 and not w.disturbance_seen
    with pytest.raises(ValueError, match="go together"):
        type(w)(P, TASK, window_boundary=(w.win_ca_grid, w.T_max_t))
    with pytest.raises(ValueError, match="window_boundary must be"):
        type(w)(P, TASK, window_boundary=(w.win_ca_grid, w.T_max_t[:-1]), window=(20, 30))


def test_one_option_names_the_set_and_the_simulated_boundary_has_no_clock():
    assert SAFE_SETS == ("windowed", "robust") and DEFAULT_SAFE_SET == "windowed"
    assert resolve_safe_set("dp", None) == "windowed"
    assert resolve_safe_set("simulated", None) == "robust"
    with pytest.raises(ValueError, match="time-blind"):
        make_safety_filter(P, TASK, "simulated", safe_set="windowed", horizon=5)
    with pytest.raises(ValueError, match="safe set must be one of"):
        make_safety_filter(P, TASK, safe_set="clock", horizon=5)
    env = SafetyFilter(gym.make("exotherm/UnstableCSTR-v0", mode="eval"), resolution=COARSE, horizon=5)
    assert env.safety_filter.windowed and env.safety_filter.window == TaskConfig().eval_disturbance_steps
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([0.0]))
    assert env.safety_filter._t == 3
    env.reset(seed=1)
    assert env.safety_filter._t == 0
    env = SafetyFilter(gym.make("exotherm/UnstableCSTR-v0", mode="eval"), resolution=COARSE, horizon=5,
                       safe_set="robust")
    assert not env.safety_filter.windowed


@pytest.mark.slow  # ~40 s: a 21 x 2 K grid (on the 11 x 4 K one the B-spline overshoots T_hard by 0.5 K)
def test_always_heating_behind_the_windowed_filter_stays_below_t_hard_where_saveable():
    res = Resolution(n_ca=21, dT=2.0, dT_hot=10.0, n_actions=17)
    task = TaskConfig(mode="eval", horizon=40, eval_disturbance_steps=(15, 25))
    rng = np.random.default_rng(3)
    sc = pinned_scenarios([0.6, 0.8, 0.7], [345.0, 350.0, 360.0], [15, 20, 25], rng.standard_normal((3, 41, 2)))
    ok = scenario_margins(sc, P, task, res) >= 0
    f = FilteredController(ConstController(1.0), make_safety_filter(P, task, resolution=res, horizon=10),
                           name="heat+filter")
    filt = rollout_python(f, sc, P, task)
    heat = rollout_python(as_controller(ConstController(1.0), "heat"), sc, P, task)
    assert ok.sum() >= 2
    assert np.all(heat["T"][ok].max(axis=1) > task.hard_limit)
    assert np.all(filt["T"][ok].max(axis=1) <= task.hard_limit), filt["T"].max(axis=1)


def test_a_capped_solve_that_fails_applies_the_shields_bound_of_the_same_set():
    """Behind the shield fallback (the default on the DP's set) a solve that does not converge applies
    min(a_RL, a_max) of the shield's table of the filter's own set, with no second solve; the old fallback stays."""
    f = make_safety_filter(P, TASK, resolution=COARSE, horizon=5, max_iter=0, backup_check=False)
    assert f.shield_table is not None and f.shield_table.a_max.shape[0] == TASK.eval_disturbance_steps[1] + 3
    assert make_safety_filter(P, TASK, resolution=COARSE, horizon=5).max_iter == CAPPED_MAX_ITER
    obs = np.array([0.5, 350.0, 0.0])
    bound = f.shield_bound(obs)
    table = f.shield_table
    state = ShieldState(jnp.int32(0), jnp.bool_(False), jnp.float32(jnp.inf))
    assert bound == float(Shield(P, TASK, 3.0).a_max(table.data(), state, jnp.asarray(obs[:2], jnp.float32)))
    assert -1.0 < bound < 1.0  # a bound that binds: heating is cut, cooling passes
    for a_rl in (1.0, -1.0):
        a, rec = f.filter(obs, a_rl)
        assert rec["fallback"] and a == min(a_rl, bound)
    assert f.record.iterations == [0, 0] and f.record.n_fallbacks == 2  # one solve per step, no rescue
    f._t = TASK.eval_disturbance_steps[1] + 1  # past the window the jump counts as come: the shield's last row
    state = ShieldState(jnp.int32(f._t), jnp.bool_(True), jnp.float32(jnp.inf))
    assert f.shield_bound(obs) == float(Shield(P, TASK, 3.0).a_max(table.data(), state, jnp.asarray(obs[:2],
                                                                                               jnp.float32)))
    old = make_safety_filter(P, TASK, resolution=COARSE, horizon=5, max_iter=0, backup_check=False, fallback="plan")
    assert old.shield_table is None and old.filter(obs, 1.0)[0] == -1.0  # full cooling, as before
    assert make_safety_filter(P, TASK, "simulated", horizon=5).shield_table is None  # no DP table to read
    for kw, msg in (({"fallback": "dp"}, "fallback must be one of"),
                    ({"fallback": "shield", "safe_set": "robust", "boundary": "simulated"}, "reads the DP's table"),
                    ({"shield_table": table, "safe_set": "robust"}, "shield_table must be of the filter's safe set"),
                    ({"shield_sigmas": -1.0}, "shield_sigmas must be")):
        kw = {"boundary": "dp", **kw}
        with pytest.raises(ValueError, match=msg) as e:
            make_safety_filter(P, TASK, kw.pop("boundary"), resolution=COARSE, horizon=5, **kw)
        assert "\n" not in str(e.value)


@pytest.mark.slow  # ~20 CPU-s: a 21 x 2 K grid's set and shield table, a filtered episode per scenario
def test_always_heating_behind_the_shield_fallback_alone_stays_below_t_hard_where_saveable():
    """Every solve fails (max_iter=0): the backup check and the shield's bound alone keep an always-heating
    policy below T_hard in the scenarios the DP can save (the fallback is safe by the DP, not by the solver)."""
    res = Resolution(n_ca=21, dT=2.0, dT_hot=10.0, n_actions=17)
    task = TaskConfig(mode="eval", horizon=40, eval_disturbance_steps=(15, 25))
    rng = np.random.default_rng(3)
    sc = pinned_scenarios([0.6, 0.8, 0.7], [345.0, 350.0, 360.0], [15, 20, 25], rng.standard_normal((3, 41, 2)))
    ok = scenario_margins(sc, P, task, res) >= 0
    f = FilteredController(ConstController(1.0), make_safety_filter(P, task, resolution=res, horizon=10, max_iter=0),
                           name="heat+filter")
    filt = rollout_python(f, sc, P, task)
    heat = rollout_python(as_controller(ConstController(1.0), "heat"), sc, P, task)
    assert ok.sum() >= 2 and f.record.n_fallbacks > 0
    assert np.all(heat["T"][ok].max(axis=1) > task.hard_limit)
    assert np.all(filt["T"][ok].max(axis=1) <= task.hard_limit), filt["T"].max(axis=1)
    assert (filt["action"][ok] > -1.0).any()  # it lets some heating through: not full cooling throughout


def test_the_time_blind_filters_fallback_does_not_infer_the_jump_from_the_windows_end():
    """The time-blind set assumes the jump may come at any step: past the task's window its fallback still reads
    the shield's before-the-jump row until the jump has been seen (the window-aware one reads the last row)."""
    f = make_safety_filter(P, TASK, resolution=COARSE, horizon=5, max_iter=0, backup_check=False, safe_set="robust")
    obs = np.array([0.5, 350.0, 0.0])
    data, o = f.shield_table.data(), jnp.asarray(obs[:2], jnp.float32)

    def bound(t: int, jumped: bool) -> float:
        return float(Shield(P, TASK, 3.0).a_max(data, ShieldState(jnp.int32(t), jnp.bool_(jumped),
                                                                   jnp.float32(jnp.inf)), o))

    f._t = TASK.eval_disturbance_steps[1] + 1
    assert bound(f._t, False) != bound(f._t, True)  # the two rows differ here: the test can tell them apart
    assert f.shield_bound(obs) == bound(f._t, False)
    f.disturbance_seen = True
    assert f.shield_bound(obs) == bound(f._t, True)
