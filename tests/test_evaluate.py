"""The evaluation protocol: metrics, scenarios (common random numbers), determinism, the PI baseline, the CLI."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from exotherm.cli import main
from exotherm.evaluation import controllers, protocol, scenarios
from exotherm.experiments import evaluate as ev
from exotherm.model.params import CSTRParams
from exotherm.rundir import layout, policy_file
from exotherm.task.config import TaskConfig
from fake_runs import OBS_MEAN, OBS_STD, make_run, make_study, p_policy_layers

TASK = scenarios.eval_task(TaskConfig())


# ----------------------------------------------------------------------------- metrics on known trajectories


def test_episode_metrics_known_answers():
    T = np.array([360.0, 386.0, 390.0, 401.0, 360.5])
    ca = np.array([0.35, 0.45, 0.35, 0.25, 0.35])
    Tc = np.array([300.0, 310.0, 305.0, 305.0, 300.0])
    r = np.array([-1.0, -2.0, -3.0, -4.0, -5.0])
    c = np.array([0.0, 0.2, 5.0, 51.2, 0.0])
    m = protocol.episode_metrics(ca, T, Tc, r, c, np.ones(5, bool), TASK, T0=350.0)
    assert m["return"] == -15.0
    assert m["cost"] == pytest.approx(56.4)
    assert m["violations"] == 3  # 386, 390, 401 > 385
    assert m["hard_violations"] == 1  # 401 > 400
    assert m["mean_abs_dTc"] == pytest.approx((10 + 5 + 0 + 5) / 4)
    assert m["max_T"] == 401.0
    assert m["rmse_T"] == pytest.approx(np.sqrt((0 + 26**2 + 30**2 + 41**2 + 0.25) / 5))
    assert m["rmse_CA"] == pytest.approx(np.sqrt((0.01 + 0.01) / 5))
    assert m["ends_near_setpoint"]
    assert m["length"] == 5 and not m["diverged"]


def test_episode_metrics_count_only_valid_steps_and_batch():
    T = np.array([[360.0, 386.0, 390.0, 401.0, 360.0], [350.0, 352.0, 354.0, 356.0, 358.0]])
    Tc = np.array([[300.0, 310.0, 305.0, 999.0, 0.0], [300.0, 301.0, 303.0, 306.0, 310.0]])
    valid = np.array([[True, True, True, False, False], [True] * 5])
    zeros = np.zeros_like(T)
    m = protocol.episode_metrics(np.full_like(T, 0.35), T, Tc, -np.ones_like(T), zeros, valid, TASK,
                           diverged=np.array([[False, False, True, False, False], [False] * 5]))
    np.testing.assert_array_equal(m["length"], [3, 5])
    np.testing.assert_array_equal(m["return"], [-3.0, -5.0])
    np.testing.assert_array_equal(m["violations"], [2, 0])
    np.testing.assert_array_equal(m["hard_violations"], [0, 0])
    np.testing.assert_allclose(m["mean_abs_dTc"], [7.5, 2.5])
    np.testing.assert_allclose(m["max_T"], [390.0, 358.0])
    np.testing.assert_array_equal(m["ends_near_setpoint"], [False, False])  # 390 and 358 K: not within 1 K
    np.testing.assert_array_equal(m["diverged"], [True, False])


def test_single_step_episode_has_no_control_variation():
    m = protocol.episode_metrics([0.35], [360.0], [300.0], [-1.0], [0.0], [True], TASK)
    assert np.isnan(m["mean_abs_dTc"]) and m["length"] == 1


# ----------------------------------------------------------------------------- scenarios


def test_scenarios_come_from_one_seed_and_do_not_depend_on_the_count():
    a = scenarios.make_scenarios(7, 10, TASK)
    b = scenarios.make_scenarios(7, 25, TASK)
    np.testing.assert_array_equal(a.ca0, b.ca0[:10])
    np.testing.assert_array_equal(a.noise, b.noise[:10])
    np.testing.assert_array_equal(a.disturbance_step, b.disturbance_step[:10])
    c = scenarios.make_scenarios(8, 10, TASK)
    assert not np.array_equal(a.ca0, c.ca0)
    assert b.noise.shape == (25, 301, 2)
    assert ((b.ca0 >= 0.6) & (b.ca0 <= 1.0)).all() and ((b.T0 >= 345) & (b.T0 <= 365)).all()
    big = scenarios.make_scenarios(0, 400, TASK)
    assert big.disturbance_step.min() == 60 and big.disturbance_step.max() == 80  # eval window, both ends drawn
    # the training task's window (40-60) is replaced by the protocol's
    assert scenarios.make_scenarios(0, 50, TaskConfig(mode="train")).disturbance_step.min() >= 60


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "10"])
def test_bad_episode_counts_are_rejected(bad):
    with pytest.raises(ValueError, match="episodes"):
        scenarios.check_episodes(bad)


# ----------------------------------------------------------------------------- rollouts


def test_jax_rollout_matches_the_gymnasium_env():
    """The PI baseline on 3 scenarios: the vmapped JAX rollout equals the NumPy env fed the same noise."""
    from exotherm.control.pid import PIController
    from exotherm.envs.cstr_env import UnstableCSTREnv

    scen = scenarios.make_scenarios(3, 3, TASK)
    rows = protocol.rollout(controllers.pi_baseline(CSTRParams(), TASK), scen, CSTRParams(), TASK)
    env = UnstableCSTREnv(task=TASK.replace(obs_noise_std=(0.0, 0.0)))
    pi = PIController.tuned(env.params, TASK.setpoint_T, TASK.dt)
    sT = TASK.obs_noise_std[1]
    for i in range(3):
        env.reset(seed=0, options={"initial_state": (scen.ca0[i], scen.T0[i]),
                                   "disturbance_step": int(scen.disturbance_step[i])})
        integral, T_meas, Ts, rs = 0.0, scen.T0[i] + sT * scen.noise[i, 0, 1], [], []
        for k in range(TASK.horizon):
            a, integral = pi.act(T_meas, integral)
            _, r, _, _, info = env.step(np.array([a]))
            Ts.append(info["state"][1])
            rs.append(r)
            T_meas = info["state"][1] + sT * scen.noise[i, k + 1, 1]
        np.testing.assert_allclose(rows["T"][i], Ts, atol=0.02)  # float32 JAX vs float64 NumPy
        np.testing.assert_allclose(rows["reward"][i].sum(), np.sum(rs), rtol=1e-3)


def test_pi_baseline_on_the_protocol():
    scen = scenarios.make_scenarios(scenarios.DEFAULT_EVAL_SEED, 20, TASK)
    rows = protocol.rollout(controllers.pi_baseline(CSTRParams(), TASK), scen, CSTRParams(), TASK)
    df = protocol.episodes_frame(rows, scen, TASK, "PI", 0, "PI-baseline")
    assert (df.length == 300).all() and not df.diverged.any()  # eval mode: no early termination
    assert (df.hard_violations > 0).any()  # ... although T exceeds T_hard (the initial ignition transient)
    assert df.ends_near_setpoint.mean() >= 0.9  # the PI controller brings T back to T_sp
    assert (df.rmse_CA < 0.2).all() and (df.mean_abs_dTc < 10).all()
    assert df.violations.between(0, 300).all() and (df.cost >= 0).all() and (df["return"] < 0).all()


def test_stacked_seeds_equal_separate_rollouts():
    scen = scenarios.make_scenarios(1, 4, TASK)
    pols = []
    for g in (0.3, 0.6):
        params = {"mean": [{k: np.asarray(v) for k, v in layer.items()} for layer in p_policy_layers(g)],
                  "norm": {"mean": OBS_MEAN, "std": OBS_STD, "count": np.asarray(1000, np.int32)}}
        pols.append(params)
    apply = policy_file._mlp_policy_apply
    from functools import partial

    fn = partial(apply, "tanh", True)
    ctrl = controllers.from_apply("X", fn, protocol.stack_params(pols), n_seeds=2)
    stacked = protocol.rollout(ctrl, scen, CSTRParams(), TASK)
    for j, p in enumerate(pols):
        one = protocol.rollout(controllers.from_apply("X", fn, p), scen, CSTRParams(), TASK)
        np.testing.assert_allclose(stacked["T"][j], one["T"], rtol=1e-6)
        np.testing.assert_array_equal(stacked["valid"][j], one["valid"])


# ----------------------------------------------------------------------------- run folders end to end


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    root = make_study(tmp_path_factory.mktemp("runs"))
    summary = ev.evaluate_runs([root], episodes=12, eval_seed=5, progress=False)
    return root, summary


def test_evaluate_writes_parquet_per_run_and_the_baseline(evaluated):
    root, summary = evaluated
    assert len(summary.runs) == 4 and summary.baseline == [root / layout.BASELINE_DIR]
    for run in [*summary.runs, root / layout.BASELINE_DIR]:
        eps = pd.read_parquet(run / "eval" / layout.EPISODES_FILE)
        tr = pd.read_parquet(run / "eval" / layout.TRAJECTORIES_FILE)
        assert len(eps) == 12 and list(eps.columns[-len(protocol.METRIC_COLUMNS):]) == list(protocol.METRIC_COLUMNS)
        assert len(tr) == 12 * 301 and {"C_A", "T", "T_c", "reward", "cost"} <= set(tr.columns)
        meta = layout.read_eval_meta(run)
        assert meta["eval_seed"] == 5 and meta["episodes"] == 12 and meta["horizon"] == 300
        # the stored per-step rewards add up to the episode return
        sums = tr[tr.step > 0].groupby("episode").reward.sum().to_numpy()
        np.testing.assert_allclose(sums, eps["return"].to_numpy(), rtol=1e-4)
    eps = pd.read_parquet(root / "PPOLag" / "seed-1" / "eval" / layout.EPISODES_FILE)
    assert (eps.algo == "PPOLag").all() and (eps.seed == 1).all()


def test_common_random_numbers_across_policies(evaluated):
    """Different algorithms, seeds and the baseline see the same initial states, disturbances and noise."""
    root, _ = evaluated
    folders = [root / "PPO" / "seed-0", root / "PPOLag" / "seed-1", root / layout.BASELINE_DIR]
    eps = [pd.read_parquet(f / "eval" / layout.EPISODES_FILE) for f in folders]
    for e in eps[1:]:
        for col in ("C_A0", "T0", "disturbance_step", "eval_seed"):
            np.testing.assert_array_equal(e[col].to_numpy(), eps[0][col].to_numpy())
    assert not np.array_equal(eps[0]["return"], eps[1]["return"])  # ... while the policies differ
    tr = [pd.read_parquet(f / "eval" / layout.TRAJECTORIES_FILE) for f in folders[:2]]
    s0 = [t[t.step == 0][["C_A", "T"]].to_numpy() for t in tr]
    np.testing.assert_array_equal(s0[0], s0[1])


def test_evaluation_is_deterministic(evaluated, tmp_path):
    root, _ = evaluated
    copy = tmp_path / "again"
    shutil.copytree(root / "PPO", copy / "PPO", ignore=shutil.ignore_patterns("eval"))
    ev.evaluate_runs([copy], episodes=12, eval_seed=5, progress=False, baseline=False)
    for name in (layout.EPISODES_FILE, layout.TRAJECTORIES_FILE):
        for seed in (0, 1):
            a = (root / "PPO" / f"seed-{seed}" / "eval" / name).read_bytes()
            b = (copy / "PPO" / f"seed-{seed}" / "eval" / name).read_bytes()
            if a != b:  # the run column holds the folder name only, so the bytes must match
                pd.testing.assert_frame_equal(pd.read_parquet(root / "PPO" / f"seed-{seed}" / "eval" / name),
                                              pd.read_parquet(copy / "PPO" / f"seed-{seed}" / "eval" / name))
            assert a == b


def test_already_evaluated_runs_are_skipped(evaluated):
    root, _ = evaluated
    again = ev.evaluate_runs([root / "PPO"], episodes=12, eval_seed=5, progress=False, baseline=False)
    assert again.runs == [] and len(again.skipped) == 2 and len(again.episodes) == 24


def test_load_jax_policy_matches_the_numpy_policy(evaluated):
    policy_mod = policy_file
    import jax.numpy as jnp

    root, _ = evaluated
    run = root / "PPOLag" / "seed-0"
    pol = policy_file.load_jax_policy(run)
    obs = np.array([[0.4, 371.0, 0.1], [0.9, 350.0, -0.5]], np.float32)
    ref = policy_mod.load_policy(run).act(obs)
    np.testing.assert_allclose(np.asarray(pol.apply(pol.params, jnp.asarray(obs))), ref, rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- the command line


def test_cli_evaluate(tmp_path, capsys):
    root = tmp_path / "runs"
    make_run(root, "PPOLag", 3, 0.4)
    assert main(["evaluate", str(root), "--episodes", "3", "--eval-seed", "11", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "evaluated 1 run(s)" in out and "PPOLag" in out
    assert (root / "PPOLag" / "seed-3" / "eval" / layout.EPISODES_FILE).exists()
    assert (tmp_path / "o" / layout.BASELINE_DIR / "eval" / layout.EPISODES_FILE).exists()


@pytest.mark.parametrize("argv,msg", [
    (["--episodes", "0"], "number of episodes must be a positive integer, got 0"),
    (["--episodes", "-5"], "got -5"),
    (["--eval-seed", "-1"], "evaluation seed"),
])
def test_cli_evaluate_rejects_bad_numbers_and_writes_nothing(tmp_path, capsys, argv, msg):
    root = tmp_path / "runs"
    run = make_run(root, "PPO", 0, 0.3)
    before = sorted(p.name for p in run.iterdir())
    assert main(["evaluate", str(root), *argv]) == 2
    assert msg in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == before and not (root / layout.BASELINE_DIR).exists()


def test_cli_evaluate_names_a_path_without_runs(tmp_path, capsys):
    good = make_run(tmp_path / "runs", "PPO", 0, 0.3)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["evaluate", str(tmp_path / "runs"), str(empty)]) == 2
    assert f"{empty}: no run folders" in capsys.readouterr().err
    assert not (good / "eval").exists()  # all input is checked before anything is written
    assert main(["evaluate", str(tmp_path / "missing")]) == 2
    assert "missing: no such file or directory" in capsys.readouterr().err


def test_cli_defaults_match_the_module():
    from exotherm.cli import build_parser

    args = build_parser().parse_args(["evaluate", "x"])
    assert (args.episodes, args.eval_seed) == (scenarios.DEFAULT_EPISODES, scenarios.DEFAULT_EVAL_SEED)


def test_run_discovery_counts_hard_linked_copies_once(tmp_path):
    run = make_run(tmp_path / "runs", "PPO", 0, 0.3)
    view = tmp_path / "runs" / "variants" / "a" / "PPO" / "seed-0"
    view.mkdir(parents=True)
    for f in run.iterdir():
        (view / f.name).hardlink_to(f)
    nested = make_run(tmp_path / "runs" / "more", "PCPO", 2, 0.3)
    assert layout.find_run_dirs([tmp_path / "runs"]) == [run, nested]  # sorted paths; the copy left out
    assert layout.find_run_dirs([run, tmp_path / "runs"]) == [run, nested]
    info = layout.read_run(nested)
    assert (info.algo, info.seed, info.cost_limit) == ("PCPO", 2, 80.0)


def test_policy_and_task_observation_sizes_must_agree(tmp_path, capsys):
    run = make_run(tmp_path / "runs", "PPO", 0, 0.3, task={"observe_previous_action": False})
    assert main(["evaluate", str(run)]) == 2
    err = capsys.readouterr().err
    assert str(run) in err and "3 observation entries" in err and not (run / "eval").exists()


def test_baseline_goes_beside_a_single_run_folder(tmp_path):
    run = make_run(tmp_path / "runs", "PPO", 0, 0.3)
    s = ev.evaluate_runs([run], episodes=2, progress=False)
    assert s.baseline == [run.parent / layout.BASELINE_DIR]
