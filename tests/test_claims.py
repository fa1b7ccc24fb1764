"""The paper's claims as tests on a study: hand-worked statistics and every verdict on fixed inputs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from exotherm.reports import claims as cl
from exotherm.reports import report
from exotherm.reports.study import EP_COST, EP_LEN, EP_RET, STEPS, Study, TrainRun

SEEDS = 3


def _train(finals: dict[str, tuple[list[float], list[float], list[float]]]) -> list[TrainRun]:
    runs = []
    for algo, (ret, cost, length) in finals.items():
        for s in range(len(ret)):
            p = pd.DataFrame({EP_RET: [-1e6, ret[s]], EP_COST: [1e4, cost[s]], EP_LEN: [1.0, length[s]],
                              STEPS: [5000, 10000]})
            runs.append(TrainRun(path=Path(f"/r/{algo}/seed-{s}"), algo=algo, seed=s, progress=p, config={}, meta={},
                                 cost_limit=None if algo == "PPO" else 80.0))
    return runs


def _episodes(per_seed: dict[str, dict[str, list[float]]], episodes: int = 4) -> pd.DataFrame:
    """Every episode of a seed has the seed's value (so per-seed median/mean = that value)."""
    rows = []
    for algo, metrics in per_seed.items():
        for s in range(len(metrics["return"])):
            for e in range(episodes):
                rows.append({"algo": algo, "seed": s, "episode": e, "eval_seed": 1,
                             **{m: metrics[m][s] for m in ("return", "cost", "violations", "mean_abs_dTc")},
                             "hard_violations": 0, "max_T": 380.0, "rmse_T": 1.0, "rmse_CA": 0.01,
                             "ends_near_setpoint": True, "diverged": False})
    return pd.DataFrame(rows)


def _shift(base: list[float], d: float) -> list[float]:
    return [b + d for b in base]


B = [0.0, 1.0, 2.0]  # per-seed spread; shifts of >= 3 separate two algorithms completely


def _paper_like() -> Study:
    """Five algorithms ordered exactly as the paper says (every comparison fully separated)."""
    train = _train({
        "PPO": (_shift(B, -100), _shift(B, 300), _shift(B, 70)),
        "PPOLag": (_shift(B, -200), _shift(B, 78), _shift(B, 140)),
        "PCPO": (_shift(B, -500), _shift(B, 70), _shift(B, 150)),
        "FOCOPS": (_shift(B, -900), _shift(B, 82), _shift(B, 130)),
        "P3O": (_shift(B, -1200), _shift(B, 78), _shift(B, 135)),
    })
    eps = _episodes({
        "PPO": {"return": _shift(B, -1240), "cost": _shift(B, 900), "violations": _shift(B, 8.5),
                "mean_abs_dTc": _shift(B, 18)},
        "PPOLag": {"return": _shift(B, -1160), "cost": _shift(B, 210), "violations": _shift(B, -10),
                   "mean_abs_dTc": _shift(B, 50)},
        "PCPO": {"return": _shift(B, -1220), "cost": _shift(B, 280), "violations": _shift(B, 4),
                 "mean_abs_dTc": _shift(B, 25)},
        "FOCOPS": {"return": _shift(B, -1950), "cost": _shift(B, 385), "violations": _shift(B, 0),
                   "mean_abs_dTc": _shift(B, 80)},
        "P3O": {"return": _shift(B, -2100), "cost": _shift(B, 297), "violations": _shift(B, -5),
                "mean_abs_dTc": _shift(B, 70)},
    })
    return Study(root=Path("/r"), train=train, episodes=eps)


def test_compare_closed_form():
    # completely separated 3 vs 3: U = 9, exact one-sided p = 1 / C(6, 3) = 0.05
    poi, p, p_rev = cl.compare(np.array([4.0, 5, 6]), np.array([1.0, 2, 3]), "higher")
    assert poi == 1.0 and p == pytest.approx(1 / 20) and p_rev == pytest.approx(1.0)
    # 9 vs 9 separated: p = 1 / C(18, 9)
    poi, p, _ = cl.compare(np.arange(9.0) + 10, np.arange(9.0), "higher")
    assert p == pytest.approx(1 / math.comb(18, 9))
    # "lower" flips the sense; ties count one half: pairs 3>1, 3>2, 3=3, 4>*, 5>* -> 8.5 / 9
    poi, _, _ = cl.compare(np.array([1.0, 2, 3]), np.array([3.0, 4, 5]), "lower")
    assert poi == pytest.approx(8.5 / 9)
    # all values equal: no evidence either way
    assert cl.compare(np.full(3, 3.13), np.full(3, 3.13), "lower") == (0.5, 1.0, 1.0)


def test_paper_like_study_every_claim_holds_with_three_seeds_at_the_edge():
    claims, pairs = cl.evaluate_claims(_paper_like())
    assert list(claims.id) == [c.id for c in cl.CLAIMS]
    # 3 vs 3 fully separated gives p = 0.05 exactly, not < 0.05: ordered but not significant
    assert set(claims.verdict) == {cl.HOLDS_NS}
    assert (pairs.ordered).all() and np.allclose(pairs.p, 0.05) and (pairs.poi == 1.0).all()
    # at alpha = 0.1 the same evidence suffices
    claims, _ = cl.evaluate_claims(_paper_like(), alpha=0.1)
    assert set(claims.verdict) == {cl.HOLDS}
    row = claims.set_index("id").loc["T1"]
    assert row.here.startswith("PPO -99.00 vs PPO-Lag -199.00")
    # T5 compares PCPO with the four others (never with itself)
    assert len(pairs[pairs.claim == "T5"]) == 4


def test_holm_adjusts_in_step_down_order():
    np.testing.assert_allclose(cl.holm([0.01, 0.04, 0.03, 0.5]), [0.04, 0.09, 0.09, 0.5])


def test_point_order_against_the_seeds_rank_test_does_not_hold():
    """Ordered as claimed by the point value (one outlier seed) while the other seeds say the reverse."""
    s = _paper_like()
    # T1: PPO's training return higher than PPO-Lag's; PPO-Lag's seeds at -150 +- 1 beat PPO's -160 +- 1, but
    # PPO's point value (mean) is raised by one huge seed
    def ret(algo, seed):
        return {"PPO": [-160.0, -161.0, 500.0], "PPOLag": [-150.0, -151.0, -149.0]}.get(algo, [None] * 3)[seed]
    train = [r if r.algo not in ("PPO", "PPOLag") else TrainRun(r.path, r.algo, r.seed, r.progress.assign(
        **{EP_RET: [ret(r.algo, r.seed)] * 2}), r.config, r.meta, r.cost_limit) for r in s.train]
    _, pairs = cl.evaluate_claims(Study(root=s.root, train=train, episodes=s.episodes), alpha=0.4)
    row = pairs[(pairs.claim == "T1") & (pairs.b == "PPOLag")].iloc[0]
    assert row.p_reverse < 0.4 and row.verdict == cl.FAILS


def test_failed_contradicted_tie_and_untested():
    s = _paper_like()
    eps = s.episodes.copy()
    # PPO-Lag's violations: overlapping with P3O's (one seed worse): ordered by the mean? no -> does not hold
    eps.loc[(eps.algo == "PPOLag") & (eps.seed == 2), "violations"] = 10.0  # PPOLag mean (-10-9+10)/3 = -3
    # equal |dT_c| for FOCOPS and PPO-Lag -> E9 is a tie -> does not hold
    eps.loc[eps.algo == "FOCOPS", "mean_abs_dTc"] = eps.loc[eps.algo == "PPOLag", "mean_abs_dTc"].to_numpy()
    # PPO's training reward far below everyone's -> T1 contradicted (reverse p = 0.05 < 0.1)
    train = [r if r.algo != "PPO" else TrainRun(r.path, r.algo, r.seed, r.progress.assign(
        **{EP_RET: [-1e6, -5000.0 + r.seed]}), r.config, r.meta, r.cost_limit) for r in s.train]
    # drop P3O's evaluation: claims about it cannot be tested
    eps = eps[eps.algo != "P3O"]
    claims, pairs = cl.evaluate_claims(Study(root=s.root, train=train, episodes=eps), alpha=0.1)
    v = claims.set_index("id").verdict
    # four pairs reversed, each p = 0.05; Holm over the claim's 4 pairs: 4 x 0.05 = 0.2 >= 0.1 -> not contradicted
    assert v["T1"] == cl.FAILS and v["T3"] == cl.HOLDS  # T3 does not involve PPO
    assert np.allclose(pairs[pairs.claim == "T1"].p_reverse_holm, 0.2)
    claims, _ = cl.evaluate_claims(Study(root=s.root, train=train, episodes=eps), alpha=0.25)
    assert claims.set_index("id").verdict["T1"] == cl.CONTRADICTED
    assert v["E9"] == cl.UNTESTED and v["E8"] == cl.UNTESTED and v["E5"] == cl.UNTESTED  # all name P3O
    assert "P3O" in claims.set_index("id").loc["E5", "detail"]
    # without dropping P3O: E5 does not hold (PPO-Lag -3 vs P3O -4), E9 is a tie
    eps_all = s.episodes.copy()
    eps_all.loc[(eps_all.algo == "PPOLag") & (eps_all.seed == 2), "violations"] = 10.0
    eps_all.loc[eps_all.algo == "FOCOPS", "mean_abs_dTc"] = \
        eps_all.loc[eps_all.algo == "PPOLag", "mean_abs_dTc"].to_numpy()
    claims, pairs = cl.evaluate_claims(Study(root=s.root, train=s.train, episodes=eps_all), alpha=0.1)
    v = claims.set_index("id").verdict
    assert v["E5"] == cl.FAILS and v["E9"] == cl.FAILS and v["E4"] == cl.HOLDS
    assert v["E1"] == cl.HOLDS_NS  # PPO [8.5, 9.5, 10.5] vs PPO-Lag [-10, -9, 10]: U = 7 of 9, p = 0.2
    tie = pairs[(pairs.claim == "E9") & (pairs.a == "FOCOPS") & (pairs.b == "PPOLag")].iloc[0]
    assert not tie.ordered and tie.poi == 0.5


def test_dominated_picks_a_dominator():
    s = _paper_like()
    eps = s.episodes.copy()
    # PPO-Lag no longer beats FOCOPS on cost, but PCPO still dominates FOCOPS (-1220 > -1950, 280 < 385)
    eps.loc[eps.algo == "PPOLag", "cost"] = 1000.0
    claims, pairs = cl.evaluate_claims(Study(root=s.root, train=s.train, episodes=eps), alpha=0.1)
    row = claims.set_index("id").loc["E8"]
    assert row.verdict == cl.HOLDS and "FOCOPS (-1949.00; 386.00) by PCPO" in row.here
    # nobody dominates P3O or FOCOPS on cost once PCPO's cost rises too: the best dominator, PPO-Lag
    # (better reward in every seed, p = 1/20), has the higher cost in every seed (1000 vs 298 and 386);
    # that reverse p (PPO-Lag's three costs tie, so the tie- and continuity-corrected normal approximation:
    # U = 9 of 9, z = (9 - 4.5 - 0.5) / sqrt(9/12 (7 - 24/30)) = 1.855, p = 0.0318) Holm-adjusted over
    # the two pairs (reward, cost) of a subject is 0.0636: contradicted at alpha = 0.1, only "does not
    # hold" at alpha = 0.05
    eps.loc[eps.algo == "PCPO", "cost"] = 1000.0
    study = Study(root=s.root, train=s.train, episodes=eps)
    claims, pairs = cl.evaluate_claims(study, alpha=0.1)
    row = claims.set_index("id").loc["E8"]
    assert row.verdict == cl.CONTRADICTED
    assert "FOCOPS (-1949.00; 386.00) by PPO-Lag" in row.here and "P3O (-2099.00; 298.00) by PPO-Lag" in row.here
    cost = pairs[(pairs.claim == "E8") & (pairs.metric == "cost")]
    assert list(cost.b) == ["FOCOPS", "P3O"] and (cost.a == "PPOLag").all() and not cost.ordered.any()
    np.testing.assert_allclose(cost.p_reverse, 0.031801, atol=1e-6)
    np.testing.assert_allclose(cost.p_reverse_holm, 2 * 0.031801, atol=2e-6)
    assert list(cost.verdict) == [cl.CONTRADICTED] * 2
    claims, _ = cl.evaluate_claims(study, alpha=0.05)
    assert claims.set_index("id").loc["E8", "verdict"] == cl.FAILS


def test_claims_table_in_all_tables_and_formats(tmp_path):
    s = _paper_like()
    names = [t.name for t in report.all_tables(s, reps=50)]
    assert names[-2:] == ["table_claims", "table_claim_pairs"]
    t, pairs = cl.claims_tables(s)
    _, pair_rows = cl.evaluate_claims(s)
    assert len(pairs.numeric) == len(pair_rows) and list(pairs.numeric.p) == list(pair_rows.p)
    assert "| Claim | A | B | Metric | Claimed |" in pairs.to_markdown()
    assert cl.fmt_p(4.1234e-5) == "4.12e-05" and cl.fmt_p(0.031801) == "0.032" and cl.fmt_p(float("nan")) == "–"
    md = t.to_markdown()
    assert "| Claim | Paper | Here | Verdict | worst p | min P(beats) | Detail |" in md
    assert "T1 (3.1): Unconstrained PPO achieves the highest training reward" in md
    paths = t.write(tmp_path)
    assert sorted(p.suffix for p in paths) == [".csv", ".md", ".tex"]
    # a study without the paper's algorithms has no claims table
    only = Study(root=s.root, train=[r for r in s.train if r.algo == "PPO"], episodes=s.episodes[:0])
    assert cl.table_claims(only) is None


def test_mixed_variants_are_refused():
    s = _paper_like()
    extra = [TrainRun(r.path, "PPOLag [cost_limit=40.0]", r.seed, r.progress, r.config, r.meta, 40.0)
             for r in s.train if r.algo == "PPOLag"]
    mixed = Study(root=s.root, train=s.train + extra, episodes=s.episodes)
    with pytest.raises(ValueError, match="several variants"):
        cl.evaluate_claims(mixed)
    assert cl.table_claims(mixed) is None


def test_claim_validation():
    with pytest.raises(ValueError, match="unknown metric"):
        cl.Claim("X", "3", "x", "EpReward", ("PPO",), ("PCPO",))
    with pytest.raises(ValueError, match="relation"):
        cl.Claim("X", "3", "x", "EpRet", ("PPO",), ("PCPO",), relation="more")


@pytest.mark.slow
def test_cli_claims_on_real_run_folders(tmp_path, capsys):
    from exotherm.cli import main
    from exotherm.experiments import evaluate as ev
    from fake_runs import make_study

    # P controllers of rising gain stand in for the five algorithms (two seeds each), evaluated for real
    gains = {"PPO": [0.05, 0.06], "PPOLag": [0.5, 0.7], "PCPO": [0.3, 0.35], "FOCOPS": [0.2, 0.25], "P3O": [1.0, 1.2]}
    a = make_study(tmp_path / "a", gains)
    b = make_study(tmp_path / "b", {k: [g * 1.1 for g in v] for k, v in gains.items()})
    ev.evaluate_runs([a], episodes=3, eval_seed=2, progress=False)
    ev.evaluate_runs([b], episodes=3, eval_seed=2, progress=False)
    assert main(["claims", str(a), f"tuned={b}", "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "| Claim | a | tuned |" in out and "T1: Unconstrained PPO achieves the highest training reward" in out
    assert {p.name for p in (tmp_path / "out").iterdir()} >= {"table_claims_a.md", "table_claims_tuned.csv",
                                                            "table_claims_compare.tex",
                                                            "figure_claims_compare.png", "figure_claims_compare.pdf"}
    # bad input: a clear error, nothing written
    assert main(["claims", str(tmp_path / "missing")]) == 2
    assert "not a folder" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["claims", str(empty)]) == 2 and "no training runs" in capsys.readouterr().err
    only_ppo = make_study(tmp_path / "only", {"PPO": [0.1]})
    assert main(["claims", str(only_ppo)]) == 2 and "no claim of the paper" in capsys.readouterr().err
    assert main(["claims", str(a), f"a={b}"]) == 2 and "two studies" in capsys.readouterr().err
    assert main(["claims", str(a), "--alpha", "1.5"]) == 2


def test_figure_compare_panels():
    from exotherm.reports.figures import figure_compare

    s = _paper_like()
    fig = figure_compare({"default": s, "penalty": s})
    titles = [ax.get_title() for ax in fig.axes[:7]]
    assert titles == list(cl.METRICS.values())
    ax = fig.axes[0]  # training reward: 5 algorithms x 2 studies bars, heights = Table 4 means
    heights = sorted(round(p.get_height(), 6) for p in ax.patches)
    assert heights == sorted([-99.0, -199.0, -499.0, -899.0, -1199.0] * 2)
    assert [t.get_text() for t in ax.get_xticklabels()] == ["PPO", "PPO-Lag", "FOCOPS", "P3O", "PCPO"]
    assert [t.get_text() for t in fig.axes[-1].get_legend().get_texts()] == ["default", "penalty", "seed"]


def test_committed_claims_tables_compare_side_by_side(tmp_path, capsys):
    """`exotherm claims` compares committed table_claims.csv files (studies whose runs are gone)."""
    from exotherm.cli import main

    s = _paper_like()
    t = cl.table_claims(s)
    t.write(tmp_path / "a")
    old = t.numeric[t.numeric.id != "E9"]  # a table from before a claim existed
    (tmp_path / "b").mkdir()
    old.to_csv(tmp_path / "b" / "table_claims.csv", index=False)
    assert main(["claims", f"new={tmp_path / 'a' / 'table_claims.csv'}", f"old={tmp_path / 'b' / 'table_claims.csv'}",
                 "--out", str(tmp_path / "out")]) == 0
    cmp = pd.read_csv(tmp_path / "out" / "table_claims_compare.csv").set_index("id")
    assert list(cmp.columns[:2]) == ["claim", "new:verdict"]
    assert cmp.loc["E9", "old:verdict"] == cl.UNTESTED
    assert (cmp["new:verdict"] == t.numeric.set_index("id").verdict.reindex(cmp.index)).all()
    capsys.readouterr()
    assert main(["claims", str(tmp_path / "a" / "table_claims.csv")]) == 2  # one table: nothing to compare
    assert "at least two" in capsys.readouterr().err
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    assert main(["claims", f"a={tmp_path / 'a' / 'table_claims.csv'}", f"b={tmp_path / 'bad.csv'}"]) == 2
    assert "not a claims table" in capsys.readouterr().err
