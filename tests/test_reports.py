"""Reports: table layout and pooling on fixed inputs, rliable statistics, figure panels, the HTML report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from exotherm.cli import main
from exotherm.experiments import evaluate as ev
from exotherm.reports import figures, stats, tables
from exotherm.reports.report import REPORT_FILE, build_report
from exotherm.reports.study import EP_COST, EP_LEN, EP_RET, STEPS, Study, TrainRun, load_study
from fake_runs import make_study

# ----------------------------------------------------------------------------- fixed inputs


def _run(algo, seed, ret, cost, length, limit):
    p = pd.DataFrame({EP_RET: [-1e4, ret], EP_COST: [500.0, cost], EP_LEN: [10.0, length], STEPS: [5000, 10000]})
    return TrainRun(path=Path(f"/runs/{algo}/seed-{seed}"), algo=algo, seed=seed, progress=p, config={}, meta={},
                    cost_limit=limit)


def _episodes():
    rows = []
    for algo, offset in (("PPOLag", 0.0), ("PPO", -10.0)):
        for seed in (0, 1):
            for e in range(3):
                k = seed * 3 + e  # 0..5
                rows.append({"algo": algo, "seed": seed, "episode": e, "eval_seed": 1, "return": -(k + 1) + offset,
                             "cost": 10.0 * k, "violations": k, "mean_abs_dTc": 2.0 * k, "hard_violations": 0,
                             "max_T": 380.0 + k, "rmse_T": 1.0, "rmse_CA": 0.01, "ends_near_setpoint": e != 2,
                             "diverged": False})
    return pd.DataFrame(rows)


@pytest.fixture
def fixed():
    train = [_run("PPOLag", 0, -100.0, 70.0, 150.0, 80.0), _run("PPOLag", 1, -200.0, 90.0, 250.0, 80.0),
             _run("PPO", 0, -10.0, 100.0, 50.0, None), _run("PPO", 1, -20.0, 120.0, 60.0, None),
             _run("PPO", 2, -30.0, 140.0, 70.0, None)]
    return Study(root=Path("/runs"), train=train, episodes=_episodes())


def test_table4_layout_markdown_csv_latex(fixed):
    t = tables.table4(fixed)
    md = t.to_markdown().splitlines()
    assert md[2] == "| Algorithm | Reward (mean) | Cost (mean) | Length | Seeds | Env steps |"
    assert md[3] == "| :--- | ---: | ---: | ---: | ---: | ---: |"
    assert md[4] == "| PPO | -20.00 ± 10.00 | 120.00 ± 20.00 | 60.00 ± 10.00 | 3 | 10,000 |"  # paper order
    assert md[5] == "| PPO-Lag | -150.00 ± 70.71 | 80.00 ± 14.14 | 200.00 ± 70.71 | 2 | 10,000 |"
    csv = t.to_csv().splitlines()
    assert csv[0] == ("algo,seeds,env_steps,EpRet_mean,EpRet_std,EpCost_mean,EpCost_std,EpLen_mean,EpLen_std")
    assert csv[2] == "PPOLag,2,10000,-150,70.7107,80,14.1421,200,70.7107"
    tex = t.to_latex()
    assert r"\begin{tabular}{lrrrrr}" in tex and r"\toprule" in tex and r"\bottomrule" in tex
    assert r"PPO-Lag & -150.00 $\pm$ 70.71 & 80.00 $\pm$ 14.14 & 200.00 $\pm$ 70.71 & 2 & 10,000 \\" in tex
    assert r"\label{tab:table4_training}" in tex


def test_table5_pooling(fixed):
    t = tables.table5(fixed)
    row = t.numeric.set_index("algo").loc["PPOLag"]
    # point: over all seeds x episodes; std: over seeds of the per-seed median / mean
    assert row.return_median == -3.5 and row.return_std == pytest.approx(np.std([-2.0, -5.0], ddof=1))
    assert row.cost_median == 25.0 and row.cost_std == pytest.approx(np.std([10.0, 40.0], ddof=1))
    assert row.violations_mean == 2.5 and row.violations_std == pytest.approx(np.std([1.0, 4.0], ddof=1))
    assert row.mean_abs_dTc_mean == 5.0
    md = t.to_markdown().splitlines()
    assert md[2] == "| Algorithm | Reward | Cost | Violation Count | \\|ΔT_c\\| [K] | Seeds × episodes |"
    assert md[5] == "| PPO-Lag | -3.50 ± 2.12 | 25.00 ± 21.21 | 2.50 ± 2.12 | 5.00 ± 4.24 | 2 × 3 |"
    tex = t.to_latex()
    assert r"$|\Delta T_c|$ [K]" in tex and r"2 $\times$ 3" in tex
    per_episode = tables.table5(fixed, spread="episodes").numeric.set_index("algo").loc["PPOLag"]
    assert per_episode.return_std == pytest.approx(np.std([-1, -2, -3, -4, -5, -6.0], ddof=1))
    with pytest.raises(ValueError, match="spread"):
        tables.table5(fixed, spread="tasks")


def test_extra_and_cost_limit_tables(fixed):
    extra = tables.table_extra(fixed).numeric.set_index("algo").loc["PPO"]
    assert extra.ends_near_setpoint_mean == pytest.approx(100 * 4 / 6) and extra.max_T_mean == 382.5
    cl = tables.table_cost_limit(fixed)
    num = cl.numeric.set_index("algo")
    assert num.loc["PPOLag", "fraction"] == 0.5 and num.loc["PPOLag", "seeds_meeting"] == 1
    assert num.loc["PPO", "cost_limit"] == 80.0 and num.loc["PPO", "fraction"] == 0.0  # the study's d
    assert "| PPO-Lag | 80 | 1/2 | 0.50 | 80.00 |" in cl.to_markdown()


def test_iqm_and_poi_tables(fixed):
    t = tables.table_iqm(fixed, reps=200)
    row = t.numeric.set_index("algo").loc["PPOLag"]
    assert row.return_iqm == pytest.approx(scipy.stats.trim_mean([-1, -2, -3, -4, -5, -6.0], 0.25))
    assert row.return_ci_low <= row.return_iqm <= row.return_ci_high
    poi = tables.table_poi(fixed, "return", reps=200).numeric.set_index(["x", "y"])
    assert poi.loc[("PPOLag", "PPO"), "poi"] == 1.0  # PPO is 10 worse on every scenario
    cost = tables.table_poi(fixed, "cost", reps=200).numeric.set_index(["x", "y"])
    assert cost.loc[("PPOLag", "PPO"), "poi"] == 0.5  # equal costs: ties count one half
    md = tables.table_poi(fixed, "return", reps=200).to_markdown()
    assert "| P(row > column) | PPO | PPO-Lag |" in md


def test_tables_write_three_formats(fixed, tmp_path):
    paths = tables.write_tables([tables.table4(fixed)], tmp_path)
    assert sorted(p.name for p in paths) == ["table4_training.csv", "table4_training.md", "table4_training.tex"]
    assert pd.read_csv(tmp_path / "table4_training.csv").shape == (2, 9)


# ----------------------------------------------------------------------------- statistics


def test_vectorised_poi_equals_rliable():
    _, metrics = stats._rliable()
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 4, (5, 7)).astype(float), rng.integers(0, 4, (6, 7)).astype(float)
    assert stats.poi(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))
    p, lo, hi = stats.probability_of_improvement(x, y[:5], reps=300)
    q, _, _ = stats.probability_of_improvement(y[:5], x, reps=300)
    assert p + q == pytest.approx(1.0) and lo <= p <= hi
    assert stats.probability_of_improvement(x, y, higher_is_better=False)[0] == pytest.approx(1 - stats.poi(x, y))
    p, lo, hi = stats.probability_of_improvement(x, y, reps=300)  # run counts may differ
    assert lo <= p <= hi
    state = np.random.get_state()[1].copy()
    stats.iqm_with_ci({"a": x}, reps=10, seed=5)
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # the global RNG is left as it was


def test_iqm_ci_is_reproducible():
    x = np.random.default_rng(1).normal(size=(9, 20))
    a = stats.iqm_with_ci({"a": x}, reps=300, seed=3)["a"]
    b = stats.iqm_with_ci({"a": x}, reps=300, seed=3)["a"]
    assert a == b and a[1] < a[0] < a[2]
    assert a[0] == pytest.approx(scipy.stats.trim_mean(x.ravel(), 0.25))


# ----------------------------------------------------------------------------- a fake evaluated study


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    root = make_study(tmp_path_factory.mktemp("study"))
    ev.evaluate_runs([root], episodes=6, eval_seed=2, progress=False)
    return root


def test_figure1_panels(study_dir):
    fig = figures.figure1(load_study(study_dir))
    axes = fig.axes
    assert len(axes) == 4
    assert [a.get_ylabel() for a in axes] == ["EpRet", "EpCost", "EpLen", "final EpRet"]
    assert [a.get_xlabel() for a in axes] == ["environment steps"] * 3 + ["final EpCost"]
    assert any(ln.get_linestyle() == "--" and list(ln.get_ydata()) == [80.0, 80.0] for ln in axes[1].lines)
    assert len(axes[0].lines) == 2 and len(axes[0].collections) == 2  # mean line + std band per algorithm
    assert len(axes[3].collections) == 4  # seed points and the mean, per algorithm
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "PPO" in labels and "PPO-Lag" in labels


def test_moving_average_then_mean_over_seeds(study_dir):
    study = load_study(study_dir)
    c = figures.smoothed_curves(study, "PPOLag", "Metrics/EpRet", window=5)
    runs = study.runs_of("PPOLag")
    per_seed = [r.progress["Metrics/EpRet"].rolling(5, min_periods=1).mean().to_numpy() for r in runs]
    np.testing.assert_allclose(c["mean"], np.mean(per_seed, axis=0))
    np.testing.assert_allclose(c["std"], np.std(per_seed, axis=0, ddof=1))


def test_figure2_panels(study_dir):
    fig = figures.figure2(load_study(study_dir))
    axes = fig.axes
    assert len(axes) == 4
    assert axes[0].get_ylabel() == "$C_A$ [mol/L]" and axes[1].get_ylabel() == "$T$ [K]"
    assert axes[2].get_ylabel().startswith("$T_c$") and axes[3].get_ylabel() == "cumulative reward"
    assert [a.get_xlabel() for a in axes[:3]] == ["time [min]"] * 3
    ticks = [t.get_text() for t in axes[3].get_xticklabels()]
    assert ticks == ["PPO", "PPO-Lag", "PI (baseline)"]
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "$T > T_{soft}$ (unsafe)" in labels and "setpoint" in labels
    assert len(axes[1].lines) >= 3 + 2  # three medians, setpoint, T_hard


def test_write_figures_png_and_pdf(study_dir, tmp_path):
    out = figures.write_figures(load_study(study_dir), tmp_path)
    assert sorted(out) == ["figure1_training", "figure2_evaluation"]
    for paths in out.values():
        png, pdf = paths
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and pdf.read_bytes()[:5] == b"%PDF-"


def test_html_report_is_self_contained(study_dir, tmp_path):
    res = build_report(study_dir, tmp_path / "rep", reps=100, progress=False)
    page = res.html.read_text(encoding="utf-8")
    assert page.count("data:image/png;base64,") == 2
    assert "src=\"http" not in page and "href=\"http" not in page and "<script" not in page
    for needle in ("Table 4", "Table 5", "Interquartile mean", "Probability of improvement", "cost limit",
                   "Measured wall times", "Configurations", "Versions", "Evaluation seed"):
        assert needle in page
    names = {p.name for p in res.tables}
    assert {"table4_training.md", "table5_evaluation.tex", "table_iqm.csv", "table_poi_return.md"} <= names


def test_cli_report(study_dir, tmp_path, capsys):
    assert main(["report", str(study_dir), "-o", str(tmp_path / "r"), "--reps", "50"]) == 0
    assert (tmp_path / "r" / REPORT_FILE).exists() and "report:" in capsys.readouterr().out
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty), "-o", str(tmp_path / "r2")]) == 2
    assert "no training runs" in capsys.readouterr().err and not (tmp_path / "r2").exists()
    assert main(["report", str(study_dir), "-o", str(tmp_path / "r3"), "--reps", "0"]) == 2
    assert not (tmp_path / "r3").exists()


def test_variants_of_one_algorithm_are_told_apart_and_hard_links_count_once(tmp_path):
    root = tmp_path / "runs"
    make_study(root, algos={"PPOLag": [0.5, 0.6]})
    other = tmp_path / "other"
    make_study(other, algos={"PPOLag": [0.5]}, task={"termination_penalty": 100.0})
    (root / "penalty" / "PPOLag").mkdir(parents=True)
    (other / "PPOLag" / "seed-0").rename(root / "penalty" / "PPOLag" / "seed-0")
    view = root / "views" / "PPOLag" / "seed-1"  # a hard-linked copy, as a sweep's per-variant views
    view.mkdir(parents=True)
    for f in (root / "PPOLag" / "seed-1").iterdir():
        (view / f.name).hardlink_to(f)
    study = load_study(root)
    a, b = "PPOLag [termination_penalty=0.0]", "PPOLag [termination_penalty=100.0]"
    assert sorted(r.algo for r in study.train) == [a, a, b]
    assert study.train_algos == [a, b]
    t4 = tables.table4(study).to_markdown()
    assert "| PPO-Lag, termination penalty 100 |" in t4 and "| PPO-Lag, termination penalty 0 |" in t4
    assert figures.color(a) != figures.color(b)
    assert len(load_study(root / "PPOLag").train) == 2  # one configuration: no label
    assert load_study(root / "PPOLag").train_algos == ["PPOLag"]


def test_figure2_quantile_bands_and_limit_colours_apart_from_algorithms(study_dir):
    import matplotlib.colors as mcolors

    study = load_study(study_dir)
    fig = figures.figure2(study)
    ax_ca, ax_T = fig.axes[0], fig.axes[1]
    tr = figures.trajectory_stack(study, "PPO")
    ca = np.where(tr["valid"], tr["C_A"], np.nan)
    # the C_A band of each algorithm lies inside the range of its data (>= 0): quantiles, not median +- std
    lo_data = np.nanmin(ca)
    band_lows = [np.min(c.get_paths()[0].vertices[:, 1]) for c in ax_ca.collections if c.get_paths()]
    assert band_lows and min(band_lows) >= min(0.0, lo_data) - 1e-12
    q25, q75 = np.nanquantile(ca, [0.25, 0.75], axis=0)
    verts = ax_ca.collections[0].get_paths()[0].vertices[:, 1]
    assert np.isclose(verts, q25.min()).any() and np.isclose(verts, q75.max()).any()
    # no limit marking shares a colour with an algorithm
    algo_rgb = {mcolors.to_hex(figures.color(a)) for a in study.eval_algos}
    limit_artists = [ln for ln in ax_T.lines if ln.get_label() == "$T_{hard}$"]
    limit_artists += [p for p in ax_T.patches if p.get_label() == "$T > T_{soft}$ (unsafe)"]
    assert len(limit_artists) == 2
    for art in limit_artists:
        cols = [art.get_color()] if hasattr(art, "get_ydata") else [art.get_edgecolor(), art.get_facecolor()]
        for c in cols:
            if mcolors.to_rgba(c)[3] > 0:
                assert mcolors.to_hex(c) not in algo_rgb and mcolors.to_hex(c) not in {"#ff0000", "#d62728"}


def test_a_variant_is_named_in_words_in_the_report():
    from exotherm.reports.study import display_name

    assert display_name("PPO [reward_normalize_mode=scale, enabled=True]") == \
        "PPO, scale-only reward normaliser, shielded training"
    assert display_name("PPO+shield [enabled=False]") == "PPO + shield, unshielded training"
    assert display_name("PPOLag [hidden_sizes=[64, 64], lr=0.001]") == "PPO-Lag, hidden sizes [64, 64], lr 0.001"
    assert display_name("PPO") == "PPO"
