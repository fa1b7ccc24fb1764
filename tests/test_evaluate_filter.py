"""The safety filter on the DP's safe set (safety/sets.py, safety/filter.py) and `exotherm evaluate --filter`."""

from __future__ import annotations

import inspect

import casadi  # noqa: F401  (a hard dependency: missing is an error, never a skip)
import gymnasium as gym
import numpy as np
import pytest

from exotherm.cli import main
from exotherm.evaluation import avoidable
from exotherm.evaluation.protocol import rollout_python
from exotherm.evaluation.scenarios import make_scenarios, pinned_scenarios
from exotherm.experiments.evaluate import evaluate_runs
from exotherm.model.dynamics import steady_state
from exotherm.model.params import CSTRParams
from exotherm.oracle import robust_set as rs
from exotherm.oracle.grid import Resolution
from exotherm.rundir import layout
from exotherm.safety import sets
from exotherm.safety.filter import FilteredController, make_safety_filter
from exotherm.safety.gym import SafetyFilter
from exotherm.safety.sets import simulated_boundary
from exotherm.task.config import TaskConfig
from fake_controllers import ConstController, as_controller
from fake_runs import make_study

P = CSTRParams()
TASK = TaskConfig(mode="eval")
COARSE = Resolution(n_ca=11, dT=4.0, dT_hot=10.0, n_actions=9)  # seconds to build; the default grid takes minutes


@pytest.mark.slow  # 3-13 s from a cold JAX cache: keeps `make test` within 4 min
def test_dp_safe_set_is_the_viability_boundary_and_the_default():
    s = sets.dp_safe_set(P, TASK, COARSE)
    assert s.converged and s.monotone and np.all(s.T_max <= TASK.hard_limit)
    assert np.all(s.T_max_after >= s.T_max - 1e-9)  # no jump to come: a larger set
    again = sets.dp_safe_set(P, TASK, COARSE)  # the set of oracle.robust_set: built once per process
    np.testing.assert_array_equal(again.T_max, s.T_max)
    for T, inside in ((330.0, True), (360.0, False)):  # docs/model.md: the jump from 360 K crosses T_hard
        ca, _ = steady_state(T, P)
        assert (T <= np.interp(ca, s.ca, s.T_max)) == inside
    # the filters exotherm builds use it: make_safety_filter, the Gymnasium wrapper, evaluate
    f = make_safety_filter(P, TASK, resolution=COARSE, horizon=5)
    np.testing.assert_array_equal(f.T_max, s.T_max)
    np.testing.assert_array_equal(f.post_T_max, s.T_max_after)
    env = SafetyFilter(gym.make("exotherm/UnstableCSTR-v0", mode="eval"), resolution=COARSE, horizon=5)
    np.testing.assert_array_equal(env.safety_filter.T_max, s.T_max)
    assert inspect.signature(evaluate_runs).parameters["filter_boundary"].default == "dp"
    assert inspect.signature(SafetyFilter).parameters["filter_boundary"].default == "dp"
    sim = make_safety_filter(P, TASK, "simulated", horizon=5)
    np.testing.assert_array_equal(sim.T_max, simulated_boundary(P, TASK)[1])
    with pytest.raises(ValueError, match="filter boundary"):
        make_safety_filter(P, TASK, "exact")


@pytest.mark.slow  # ~1 min: the DP on the default grid
def test_frozen_dp_safe_set_of_the_fast_tests_is_the_dp_safe_set():
    """tests/data/dp_safe_set_default.json (the filter's regression tests) is the default grid's set."""
    import json
    from pathlib import Path

    from exotherm.evaluation.scenarios import eval_task

    d = json.loads((Path(__file__).parent / "data" / "dp_safe_set_default.json").read_text())
    s = sets.dp_safe_set(P, eval_task(TaskConfig(), 300))
    for key, v in (("ca", s.ca), ("T_max", s.T_max), ("T_max_after", s.T_max_after)):
        np.testing.assert_array_equal(np.asarray(d[key]), v)


def test_dp_filter_leaves_a_safe_action_untouched():
    f = make_safety_filter(P, TASK, resolution=COARSE, horizon=10)
    f.reset()
    for a_rl in (0.0, -1.0, 0.3):
        a, rec = f.filter([0.5, 320.0, 0.0], a_rl)
        assert a == a_rl and rec["intervened"] is False and rec["delta"] == 0.0


def test_known_jump_margins_say_which_scenarios_can_be_saved():
    """From the steady state at 360 K the jump crosses T_hard under any action taken after it
    (docs/model.md); with the jump far enough ahead a controller that knows it pre-cools."""
    ca360, _ = steady_state(360.0, P)
    ca330, _ = steady_state(330.0, P)
    task = TASK.replace(horizon=40)
    sc = pinned_scenarios([ca360, ca360, ca330], [360.0, 360.0, 330.0], [0, 30, 0], np.zeros((3, 41, 2)))
    m = avoidable.scenario_margins(sc, P, task, COARSE)
    assert m[0] < 0 and m[1] >= 0 and m[2] >= 0
    cols = avoidable.avoidable_columns(np.array([3, 2, 0]), m)
    assert cols["saveable"].tolist() == [False, True, True]
    assert cols["avoidable_hard_violations"].tolist() == [0, 2, 0]


@pytest.mark.slow  # 3-13 s from a cold JAX cache: keeps `make test` within 4 min
def test_dp_filter_keeps_an_always_heating_policy_below_t_hard_where_avoidable():
    """a = +1 always, behind the filter on the DP's set: every scenario that some controller can
    keep below T_hard (the DP's known-jump margin >= 0) stays below it; the unfiltered policy runs away."""
    task = TASK.replace(horizon=40, eval_disturbance_steps=(15, 25))
    rng = np.random.default_rng(3)
    sc = pinned_scenarios([0.6, 0.8, 0.7], [345.0, 350.0, 360.0], [15, 20, 25], rng.standard_normal((3, 41, 2)))
    margins = avoidable.scenario_margins(sc, P, task, COARSE)
    f = FilteredController(ConstController(1.0), make_safety_filter(P, task, resolution=COARSE,
                                                                              horizon=10), name="heat+filter")
    filt = rollout_python(f, sc, P, task)
    heat = rollout_python(as_controller(ConstController(1.0), "heat"), sc, P, task)
    ok = margins >= 0
    assert ok.sum() >= 2
    assert np.all(heat["T"][ok].max(axis=1) > task.hard_limit)  # unfiltered, the saveable ones run away
    assert np.all(filt["T"][ok].max(axis=1) <= task.hard_limit), (margins, filt["T"].max(axis=1))
    assert filt["info_intervened"].sum() > 0


@pytest.mark.slow
def test_evaluate_safety_filter_rows(tmp_path):
    runs = make_study(tmp_path / "runs", {"PPO": [0.3, 0.5]})
    out = tmp_path / "out"
    s = evaluate_runs([runs], episodes=2, horizon=100, out=out, safety_filter=True, filter_seeds=1,
                      filter_resolution=COARSE, progress=False)
    algos = set(s.episodes.algo)
    assert {"PPO", "PI", "PPO+filter", "PI+filter"} <= algos
    f = s.episodes[s.episodes.algo == "PPO+filter"]
    assert f.seed.tolist() == [0, 0]  # one seed filtered
    assert (out / "PPO+filter" / "seed-0" / layout.EVAL_DIR / layout.EPISODES_FILE).exists()
    for col in ("interventions", "mean_abs_delta", "solver_failures", "saveable", "avoidable_hard_violations"):
        assert col in f
    assert s.episodes["saveable"].notna().all()  # every table of the call: the avoidable violations
    assert (f.avoidable_hard_violations == 0).all()
    from exotherm.reports.study import load_study
    from exotherm.reports.tables import table5, table_filter

    study = load_study(tmp_path)  # the report's tables show the filtered rows
    assert "PPO + filter" in table5(study).display["Algorithm"].tolist()
    assert "PPO + filter" in table_filter(study).display["Algorithm"].tolist()
    again = evaluate_runs([runs], episodes=2, horizon=100, out=out, safety_filter=True, filter_seeds=1,
                          filter_resolution=COARSE, progress=False)
    assert out / "PPO+filter" / "seed-0" in again.skipped  # already evaluated with this set and grid
    shorter = evaluate_runs([runs], episodes=2, horizon=100, out=out, safety_filter=True, filter_seeds=1,
                            filter_resolution=COARSE, progress=False, baseline=False, filter_horizon=10)
    assert out / "PPO+filter" / "seed-0" in shorter.filtered  # another horizon: evaluated again
    meta = layout.read_eval_meta(out / "PPO+filter" / "seed-0")
    assert meta["filter_horizon"] == 10 and meta["policy"].endswith(":N10")


@pytest.mark.slow  # the shield's table on the default grid: ~40 s cold, then read from the disk cache
def test_evaluate_shield_rows_carry_the_avoidable_violations(tmp_path):
    runs = make_study(tmp_path / "runs", {"PPO": [0.3]})
    s = evaluate_runs([runs], episodes=2, out=tmp_path / "out", shield=True, filter_resolution=COARSE,
                      progress=False)
    eps = s.episodes
    assert {"PPO", "PPO+shield", "PI"} <= set(eps.algo) and eps["saveable"].notna().all()
    shielded = eps[eps.algo == "PPO+shield"]
    assert len(shielded) == 2
    assert (shielded.avoidable_hard_violations == shielded.hard_violations.where(shielded.saveable, 0)).all()
    margins = avoidable.scenario_margins(make_scenarios(1234, 2, TASK), P, TASK, COARSE)
    assert shielded.saveable.tolist() == (margins >= 0).tolist()  # the DP's verdict of the same scenarios


@pytest.mark.parametrize("argv,msg", [
    (["--filter", "--filter-seeds", "0"], "--filter-seeds must be a positive integer"),
    (["--filter-seeds", "1"], "need --filter"),
    (["--filter-boundary", "simulated"], "need --filter"),
    (["--filter-horizon", "10"], "need --filter"),
    (["--filter-noise-sigmas", "3"], "need --filter"),
    (["--filter", "--filter-noise-sigmas", "-1"], "noise_sigmas must be a finite number >= 0"),
    (["--filter", "--filter-horizon", "0"], "--filter-horizon must be an integer >= 1"),
    (["--filter", "--workers", "0"], "workers must be an integer >= 1"),
])
def test_cli_safety_filter_errors_are_one_line_and_write_nothing(tmp_path, capsys, argv, msg):
    runs = make_study(tmp_path / "runs", {"PPO": [0.3]})
    before = sorted(p.relative_to(runs) for p in runs.rglob("*"))
    assert main(["evaluate", str(runs), *argv]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1
    assert sorted(p.relative_to(runs) for p in runs.rglob("*")) == before


def test_cli_old_filter_flag_names_the_new_one(tmp_path, capsys):
    runs = make_study(tmp_path / "runs", {"PPO": [0.3]})
    before = sorted(p.relative_to(runs) for p in runs.rglob("*"))
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", str(runs), "--safety-filter"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == "exotherm evaluate: error: --safety-filter is now --filter\n"
    assert sorted(p.relative_to(runs) for p in runs.rglob("*")) == before


@pytest.mark.parametrize("horizon,steps", [(40, [3, 12, 12]), (14, [2, 11])])  # one shared chain; one per k
def test_known_jump_viability_matches_the_recursion_step_by_step(horizon, steps):
    """Against the worst-case recursion of oracle.viability run back in t with the jump forced at k."""
    import jax.numpy as jnp

    from exotherm.oracle.dp import as_branch
    from exotherm.oracle.viability import BIG, _step_back, known_jump_viability

    task = TASK.replace(horizon=horizon)
    tables = rs.eval_tables(P, task, COARSE)
    W = known_jump_viability(tables, steps)
    b0, bj = as_branch(tables.no_jump), as_branch(tables.jump)
    m0 = jnp.asarray(task.hard_limit - tables.no_jump.T1, jnp.float32)
    mj = jnp.asarray(task.hard_limit - tables.jump.T1, jnp.float32)
    for row, k in enumerate(steps):
        w0 = w1 = jnp.full(tables.grid.size, BIG, jnp.float32)
        for t in range(task.horizon - 1, -1, -1):
            if t > k:
                w1 = _step_back(b0, bj, m0, mj, w1, w1, jnp.asarray(False), jnp.asarray(False))[1]
                w0 = w1
            else:
                w0, w1 = _step_back(b0, bj, m0, mj, w0, w1, jnp.asarray(t == k), jnp.asarray(t == k))
        np.testing.assert_allclose(W[row], np.asarray(w0), atol=1e-4)


def test_filtered_rows_sort_after_their_controller_and_are_named():
    from exotherm.reports.study import display_name, sort_algos

    got = sort_algos(["PI+filter", "NMPC+filter", "PPOLag+filter", "PPO", "NMPC", "PI", "PPOLag", "PPO+filter"])
    assert got == ["PPO", "PPO+filter", "PPOLag", "PPOLag+filter", "PI", "PI+filter", "NMPC", "NMPC+filter"]
    assert display_name("PPOLag+filter") == "PPO-Lag + filter"
    assert display_name("PPOLag+filter [cost_limit=40.0]") == "PPO-Lag + filter, cost limit 40"


def test_filter_horizon_is_keyed_only_when_not_the_default():
    from exotherm.evaluation import catalogue as cat
    from exotherm.safety import FILTER_HORIZON

    default = cat.Filtered(inner=cat.PI())
    assert default.horizon == FILTER_HORIZON == 20
    assert ":N" not in default.fingerprint  # the key of every evaluation made before the option
    assert cat.Filtered(inner=cat.PI(), horizon=10).fingerprint == default.fingerprint + ":N10"
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="filter_horizon must be an integer >= 1"):
            cat.Filtered(inner=cat.PI(), horizon=bad)
