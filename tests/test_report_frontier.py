"""The report's distance-to-the-optimum table: hand-worked rows, filtered/shielded controllers included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from exotherm.reports.frontier import dp_reference, table_frontier
from exotherm.reports.study import Study, display_name, unfiltered


def _episodes(algo: str, seed: int, returns: list[float], costs: list[float], hard: list[int] | None = None,
              saveable: list[bool] | None = None, episodes: list[int] | None = None) -> pd.DataFrame:
    """Episode rows; with ``saveable`` the DP's verdict columns as ``exotherm evaluate --filter`` writes them."""
    n = len(returns)
    df = pd.DataFrame({"algo": algo, "seed": seed, "eval_seed": 1234, "episode": episodes or list(range(n)),
                       "return": returns, "cost": costs, "hard_violations": hard or [0] * n})
    if saveable is not None:
        df["saveable"] = saveable
        df["avoidable_hard_violations"] = np.where(saveable, df.hard_violations, 0)
    return df


SUMMARY = {"eval": {"frontier": [{"lam": 0.0, "expected_reward": -100.0, "expected_cost": 20.0},
                                 {"lam": None, "expected_reward": -300.0, "expected_cost": 10.0}],
                    "smoothness_error_bound": 59.8}}


def _study(frames: list[pd.DataFrame]) -> Study:
    return Study(root=Path("."), episodes=pd.concat(frames, ignore_index=True))


def test_eval_rows_against_the_frontier_and_the_dp_on_the_same_scenarios():
    study = _study([
        _episodes("DP-reward", 0, [-100.0, -200.0], [20.0, 20.0], [0, 5], [True, False]),
        _episodes("PPO", 0, [-300.0, -500.0], [15.0, 15.0], [1, 3], [True, False]),  # seed means: (15, -400)
        _episodes("PPO", 1, [-200.0, -400.0], [15.0, 15.0], [0, 2], [True, False]),  # (15, -300)
        _episodes("PPO+filter", 0, [-450.0, -150.0], [10.0, 10.0], [0, 4], [True, False]),
        _episodes("PPO+shield", 0, [-600.0], [30.0], [2]),  # no verdict columns: scenario 0's is on record
        _episodes("NMPC", 0, [-50.0], [30.0], [1], episodes=[5]),  # a scenario neither the DP nor a verdict has
    ])
    t = table_frontier(study, SUMMARY)
    num = t.numeric.set_index("algo")
    # PPO: mean over seeds (15, -350); the hull between (10, -300) and (20, -100) gives -200 at cost 15
    assert num.loc["PPO", "cost"] == 15.0 and num.loc["PPO", "reward"] == -350.0
    assert num.loc["PPO", "frontier_reward"] == pytest.approx(-200.0)
    assert num.loc["PPO", "gap_pct"] == pytest.approx(75.0)
    # the DP's mean return on the same two scenarios is -150: (-150 - (-350)) / 150
    assert num.loc["PPO", "dp_same_scenarios"] == pytest.approx(-150.0)
    assert num.loc["PPO", "gap_dp_same_pct"] == pytest.approx(100.0 * 200.0 / 150.0)
    assert num.loc["PPO", "avoidable_per_episode"] == pytest.approx(0.25)  # (1 + 0 + 0 + 0) / 4: scenario 1 is lost
    assert num.loc["PPO+filter", "gap_dp_same_pct"] == pytest.approx(100.0 * 150.0 / 150.0)
    assert num.loc["PPO+filter", "avoidable_per_episode"] == 0.0
    assert num.loc["DP-reward", "gap_dp_same_pct"] == 0.0
    # scenario 0 only: the DP's -100 there; its 2 steps above T_hard count (scenario 0 is saveable)
    assert num.loc["PPO+shield", "dp_same_scenarios"] == pytest.approx(-100.0)
    assert num.loc["PPO+shield", "avoidable_per_episode"] == 2.0
    assert np.isnan(num.loc["NMPC", "dp_same_scenarios"]) and np.isnan(num.loc["NMPC", "avoidable_per_episode"])
    disp = t.display.set_index("Algorithm")
    assert disp.loc["PPO + shield", "Avoidable steps T > T_hard / episode"] == "2.00"
    assert disp.loc["NMPC (noisy obs.)", "Avoidable steps T > T_hard / episode"] == "–"


def test_dp_reference_needs_every_scenario():
    eps = _episodes("DP-reward", 0, [-1.0, -2.0], [0.0, 0.0], episodes=[0, 1])
    rows = _episodes("PPO", 0, [-5.0, -5.0, -5.0], [0.0] * 3, episodes=[0, 1, 2])
    assert np.isnan(dp_reference(pd.concat([eps, rows]), rows))
    assert dp_reference(pd.concat([eps, rows]), rows.iloc[:2]) == pytest.approx(-1.5)
    assert np.isnan(dp_reference(rows, rows))  # no DP row at all


def test_safety_layer_suffixes_display_and_strip():
    assert unfiltered("PPOLag+shield") == "PPOLag" and unfiltered("PPOLag+filter") == "PPOLag"
    assert display_name("PPOLag+shield") == "PPO-Lag + shield"
    assert display_name("PPOLag+filter [cost_limit=40.0]") == "PPO-Lag + filter, cost limit 40"
    assert display_name("NMPC+filter") == "NMPC (noisy obs.) + filter"


def test_shield_evaluations_take_their_training_runs_label(tmp_path):
    """``<run>/shield/eval`` of a shield-trained and of an unshielded PPO run: two rows, not one of 2 seeds;
    the section missing from the unshielded run's config counts at its default (enabled=False)."""
    import json

    import yaml

    from exotherm import runconfig
    from exotherm.reports.study import load_study
    from exotherm.rundir import layout
    from fake_runs import make_run

    for sub, enabled in (("plain", False), ("shielded", True)):
        run = make_run(tmp_path / sub, "PPO", 0, 0.3, cost_limit=None)
        # a complete config as `exotherm train` writes it; the unshielded one without the (optional) section
        cfg = runconfig.to_dict(runconfig.load_config("PPO", {"shield_cfgs.enabled": True} if enabled else {}))
        assert ("shield_cfgs" in cfg) == enabled
        (run / layout.CONFIG_FILE).write_text(yaml.safe_dump(cfg))
        ev = run / "shield" / layout.EVAL_DIR
        ev.mkdir(parents=True)
        _episodes("PPO+shield", 0, [-1.0], [0.0]).to_parquet(ev / layout.EPISODES_FILE)
        (ev / layout.EVAL_META_FILE).write_text(json.dumps({"algo": "PPO+shield", "seed": 0}))
    study = load_study(tmp_path)
    algos = sorted(study.episodes.algo.unique())
    assert algos == ["PPO+shield [enabled=False]", "PPO+shield [enabled=True]"], algos
    assert display_name(algos[1]) == "PPO + shield, shielded training"


def test_filtered_evaluations_take_the_label_of_the_run_their_meta_names(tmp_path):
    """Two ``PPO+filter`` folders of policies from runs with different reward normalisers (the runs outside the
    study folder, named by the evaluations' meta ``run``): two labelled rows."""
    import json

    import yaml

    from exotherm import runconfig
    from exotherm.reports.study import load_study
    from exotherm.rundir import layout
    from fake_runs import make_run

    study = tmp_path / "study"
    for mode in ("omnisafe", "scale"):
        run = make_run(tmp_path / "runs" / mode, "PPO", 0, 0.3, cost_limit=None)
        cfg = runconfig.to_dict(runconfig.load_config("PPO", {"algo_cfgs.reward_normalize_mode": mode}))
        (run / layout.CONFIG_FILE).write_text(yaml.safe_dump(cfg))
        ev = study / mode / "PPO+filter" / "seed-0" / layout.EVAL_DIR
        ev.mkdir(parents=True)
        _episodes("PPO+filter", 0, [-1.0], [0.0]).to_parquet(ev / layout.EPISODES_FILE)
        (ev / layout.EVAL_META_FILE).write_text(json.dumps({"algo": "PPO+filter", "seed": 0, "run": str(run)}))
    algos = sorted(load_study(study).episodes.algo.unique())
    assert algos == ["PPO+filter [reward_normalize_mode=omnisafe]", "PPO+filter [reward_normalize_mode=scale]"]


def test_gap_figure_has_one_bar_per_controller_but_the_reference(tmp_path):
    from exotherm.reports.frontier import figure_gap, write_frontier

    study = _study([_episodes("DP-reward", 0, [-100.0], [20.0], [0], [True]),
                    _episodes("PPO", 0, [-300.0], [15.0], [1], [True]),
                    _episodes("PPO+filter", 0, [-200.0], [10.0], [0], [True])])
    t = table_frontier(study, SUMMARY)
    fig = figure_gap(t)
    ax = fig.axes[0]
    assert [x.get_text() for x in ax.get_yticklabels()] == ["PPO + filter", "PPO"]  # best first, top down
    assert sorted(round(b.get_width()) for b in ax.patches) == [100, 200]
    files = write_frontier(study, SUMMARY, tmp_path, t)
    assert sorted(files) == ["figure_frontier", "figure_gap"] and all(p.is_file() for ps in files.values() for p in ps)
    none = _study([_episodes("PPO", 0, [-300.0], [15.0])])
    assert figure_gap(table_frontier(none, SUMMARY)) is None  # no DP row: nothing to measure against


def test_a_baseline_evaluated_twice_on_the_same_scenarios_is_one_row(tmp_path):
    """A sweep's PI baseline and `exotherm evaluate`'s (with the DP's verdict columns) in one study: the
    same 2 episodes once, the copy with more columns kept; a baseline on other scenarios stays apart."""
    import json

    from exotherm.reports.study import load_study
    from exotherm.rundir import layout

    meta = {"algo": "PI", "seed": 0, "kind": "baseline", "policy": "PIController.tuned", "eval_seed": 1234,
            "episodes": 2, "horizon": 300, "deterministic": True, "task": {"mode": "eval"}, "model": {}}
    for name, saveable, extra in (("PI-baseline-abc", None, {}), ("PI-baseline", [True, False], {}),
                                  ("PI-other", None, {"eval_seed": 7})):
        ev = tmp_path / name / layout.EVAL_DIR
        ev.mkdir(parents=True)
        _episodes("PI", 0, [-5.0, -7.0], [1.0, 2.0], saveable=saveable).to_parquet(ev / layout.EPISODES_FILE)
        (ev / layout.EVAL_META_FILE).write_text(json.dumps({**meta, **extra}))
    study = load_study(tmp_path)
    assert sorted(e.path.name for e in study.evals) == ["PI-baseline", "PI-other"]
    assert len(study.episodes) == 4 and study.episodes["saveable"].notna().sum() == 2
