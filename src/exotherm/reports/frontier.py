"""The DP oracle's reward-cost frontier in a report: the figure, and each algorithm's distance to it.

A study's oracle results live in ``<runs>/oracle/<mode>/summary.json`` (``exotherm oracle
--mode MODE --out <runs>/oracle/MODE``; ``exotherm reproduce`` writes them).  Training points
are each run's final EpCost and EpRet (train mode: the same quantities as the DP's E[C], E[R]
over the initial-state distribution); evaluation points each seed's mean episode cost and
reward on the protocol's scenarios (eval mode).  The DP leaves out the smoothness term
(eq. 15); its largest total, ``summary["smoothness_error_bound"]`` (59.8 per episode), bounds
the difference that makes.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.ticker import SymmetricalLogLocator

from exotherm.oracle import frontier
from exotherm.reports.figures import RC, color, pyplot, save_figure
from exotherm.reports.study import Study, display_name
from exotherm.reports.tables import Table, final_training, fmt
from exotherm.rundir import layout
from exotherm.rundir.oracle_file import SUMMARY_FILE

ORACLE_DIR = layout.ORACLE_DIR
#: The DP controllers evaluated on the protocol (colour, marker, size): stars, greys, not an algorithm's colour.
DP_STYLE = {"DP-reward": ("#000000", "*", 13), "DP-cost": ("#777777", "*", 13), "DP-reward-obs": ("#bbbbbb", "P", 10)}
MODES = ("train", "eval")


def load_frontiers(root: str | Path) -> dict[str, dict]:
    """{mode: summary} of the oracle folders ``<root>/oracle/{train,eval}`` that exist."""
    out = {}
    for mode in MODES:
        path = Path(root) / ORACLE_DIR / mode / SUMMARY_FILE
        if path.is_file():
            try:
                s = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise ValueError(f"{path}: unreadable oracle summary ({exc})") from None
            if s.get("mode") == mode and s.get("frontier"):
                out[mode] = s
    return out


def points_of(summary: Mapping) -> list[frontier.FrontierPoint]:
    return [frontier.FrontierPoint(**p) for p in summary["frontier"]]


def algo_points(study: Study, mode: str) -> dict[str, list[tuple[float, float]]]:
    """{algo: [(cost, reward) per seed]}: final training values (train) or evaluation means (eval).

    Training values only of runs that trained on a train-mode task: DAgger's and APG's (eval mode: no
    early end, the disturbance in 60-80) are not points of the train-mode frontier's task."""
    out: dict[str, list[tuple[float, float]]] = {}
    if mode == "train":
        fin = final_training(study)
        fin = fin[fin["mode"] == "train"]
        for algo, g in fin.groupby("algo", sort=False):
            out[algo] = [(float(c), float(r)) for c, r in zip(g.EpCost, g.EpRet, strict=True)
                         if np.isfinite(c) and np.isfinite(r)]
    else:
        eps = study.episodes
        if not eps.empty:
            for (algo, _), g in eps.groupby(["algo", "seed"], sort=False):
                out.setdefault(algo, []).append((float(g["cost"].mean()), float(g["return"].mean())))
    return {a: v for a, v in out.items() if v}


def figure_frontier(frontiers: Mapping[str, Sequence[frontier.FrontierPoint]], cost_limit: float | None = None,
                    algos: Mapping[str, Mapping[str, Sequence[tuple[float, float]]]] | None = None):
    """One panel per mode: the hull of (E[C], E[R]) (mixtures on the segments), the lambda-policies as
    dots, the cost limit dashed; ``algos[mode][name]`` = per-seed (cost, reward) pairs, mean as a large marker."""
    plt = pyplot()
    with plt.rc_context(RC):
        fig, axes = plt.subplots(1, len(frontiers), figsize=(5.4 * len(frontiers), 4.2), squeeze=False)
        for ax, (mode, pts) in zip(axes[0], frontiers.items(), strict=True):
            h = frontier.hull(pts)
            ax.plot([p.expected_cost for p in h], [p.expected_reward for p in h], "-", color="k", lw=1.5,
                    label="DP frontier (mixtures between dots)")
            ax.plot([p.expected_cost for p in pts], [p.expected_reward for p in pts], "o", color="k", ms=3.5)
            if cost_limit is not None and mode == "train":
                ax.axvline(cost_limit, ls="--", color="#777777", lw=1, label=f"cost limit d = {cost_limit:g}")
            for name, seeds in ((algos or {}).get(mode) or {}).items():
                c, marker, ms = DP_STYLE.get(name, (color(name), "D", 7))
                xs, ys = [s[0] for s in seeds], [s[1] for s in seeds]
                ax.plot(xs, ys, ".", color=c, alpha=0.5)
                ax.plot([np.mean(xs)], [np.mean(ys)], marker, color=c, ms=ms, mec="k", label=display_name(name))
            ax.set_xscale("symlog", linthresh=10.0)
            ax.set_yscale("symlog", linthresh=1e3)
            ax.yaxis.set_major_locator(SymmetricalLogLocator(linthresh=1e3, base=10, subs=(1.0, 2.0, 5.0)))
            ax.set_xlabel("expected episode cost E[C]")
            ax.set_ylabel("expected episode reward E[R]")
            ax.set_title(f"{mode} mode: what any policy can achieve" if mode == "train" else
                         f"{mode} mode (the protocol's task): what any policy can achieve")
            many = len((algos or {}).get(mode) or {}) > 10
            ax.legend(loc="upper left" if many else "lower left", fontsize=6 if many else 7,
                      bbox_to_anchor=(1.02, 1.0) if many else None)
        fig.tight_layout()
    return fig


def distances(pts: Sequence[frontier.FrontierPoint], cost: float, reward: float) -> dict[str, float]:
    """The frontier's best reward at ``cost``, the reward lost, the gap in % of it, and the cost above the
    frontier's minimum at ``reward``."""
    best = frontier.reward_at(pts, cost)
    least = frontier.cost_at(pts, reward)
    lost = best - reward
    return {"frontier_reward": best, "reward_lost": lost,
            "gap_pct": 100.0 * lost / abs(best) if np.isfinite(best) and best != 0 else np.nan,
            "frontier_cost": least, "cost_above": cost - least}


#: The DP controller whose episodes are the same-scenario reference of the evaluation rows.
DP_REFERENCE = "DP-reward"


def _per_scenario(episodes: pd.DataFrame, rows: pd.DataFrame, column: str) -> pd.Series | None:
    """``column`` of ``episodes`` (one value per scenario: eval seed, episode) for each of ``rows``;
    None unless every row's scenario has a value."""
    keys = ["eval_seed", "episode"]
    if rows.empty or column not in episodes or not set(keys) <= set(episodes.columns):
        return None
    known = episodes[episodes[column].notna()].drop_duplicates(keys)
    out = known.set_index(keys)[column].reindex(pd.MultiIndex.from_frame(rows[keys]))
    return None if out.isna().any() else out


def dp_reference(episodes: pd.DataFrame, rows: pd.DataFrame) -> float:
    """Mean return of the :data:`DP_REFERENCE` controller on the scenarios of ``rows`` (matched by
    eval seed and episode; NaN unless the DP ran every one of them)."""
    ret = _per_scenario(episodes[episodes.algo == DP_REFERENCE], rows, "return") if not episodes.empty else None
    return float(ret.mean()) if ret is not None else float("nan")


def dp_gap_pct(episodes: pd.DataFrame, rows: pd.DataFrame) -> float:
    """The reward ``rows`` lose against :data:`DP_REFERENCE` of ``episodes`` on the same scenarios, in % of
    |DP reward| (NaN unless the DP ran every one of them)."""
    ref = dp_reference(episodes, rows)
    reward = float(rows["return"].mean()) if not rows.empty else float("nan")
    return 100.0 * (ref - reward) / abs(ref) if np.isfinite(ref) and ref != 0 else float("nan")


def avoidable_steps(episodes: pd.DataFrame, rows: pd.DataFrame) -> pd.Series | None:
    """Per row the steps above T_hard in a scenario that some controller can keep below it: the row's
    own ``avoidable_hard_violations``, or its ``hard_violations`` where the DP's ``saveable`` verdict of
    the same scenario (eval seed, episode) is on record for another controller; None where it is not."""
    if "avoidable_hard_violations" in rows and rows["avoidable_hard_violations"].notna().all():
        return rows["avoidable_hard_violations"].astype(np.float64)
    verdict = _per_scenario(episodes, rows, "saveable") if "hard_violations" in rows else None
    if verdict is None:
        return None
    return pd.Series(np.where(verdict.to_numpy(bool), rows["hard_violations"].to_numpy(np.float64), 0.0),
                     index=rows.index)


def eval_extras(study: Study, algo: str) -> dict[str, float]:
    """Evaluation rows only: the reward lost against the DP on the same scenarios (in % of |DP reward|)
    and the avoidable steps above T_hard per episode (NaN where no controller's episodes carry the DP's verdict)."""
    eps = study.episodes
    rows = eps[eps.algo == algo]
    avoid = avoidable_steps(eps, rows)
    return {"dp_same_scenarios": dp_reference(eps, rows), "gap_dp_same_pct": dp_gap_pct(eps, rows),
            "avoidable_per_episode": float(avoid.mean()) if avoid is not None else float("nan")}


def table_frontier(study: Study, summaries: Mapping[str, Mapping]) -> Table | None:
    """Each controller's mean (cost, reward) against the frontier of each mode; in eval mode also against
    the DP's own row on the same scenarios, with the avoidable violations (filtered and shielded rows too)."""
    rows = []
    nan = {"dp_same_scenarios": np.nan, "gap_dp_same_pct": np.nan, "avoidable_per_episode": np.nan}
    for mode, s in summaries.items():
        pts = points_of(s)
        for algo, seeds in algo_points(study, mode).items():
            c, r = float(np.mean([x[0] for x in seeds])), float(np.mean([x[1] for x in seeds]))
            extra = eval_extras(study, algo) if mode == "eval" else nan
            rows.append({"mode": mode, "algo": algo, "seeds": len(seeds), "cost": c, "reward": r,
                         **distances(pts, c, r), **extra})
    if not rows:
        return None
    num = pd.DataFrame(rows)
    disp = pd.DataFrame({
        "Mode": num["mode"], "Algorithm": [display_name(a) for a in num.algo], "Seeds": num.seeds.astype(str),
        "E[C]": [fmt(x, 2) for x in num.cost], "E[R]": [fmt(x, 1) for x in num.reward],
        "Frontier E[R] at its E[C]": [fmt(x, 1) for x in num.frontier_reward],
        "Reward lost": [fmt(x, 1) for x in num.reward_lost], "Gap [%]": [fmt(x, 1) for x in num.gap_pct],
        "Cost above the frontier at its E[R]": [fmt(x, 2) for x in num.cost_above],
        "Gap to the DP, same scenarios [%]": [fmt(x, 1) for x in num.gap_dp_same_pct],
        "Avoidable steps T > T_hard / episode": [fmt(x, 2) for x in num.avoidable_per_episode]})
    bound = max(float(s.get("smoothness_error_bound", 0.0)) for s in summaries.values())
    return Table(name="table_frontier", caption="Distance to the DP frontier (reward lost at the same cost)",
                 numeric=num, display=disp,
                 notes="Train: final EpCost/EpRet per run; eval: mean episode cost/reward per seed on the protocol's "
                       "scenarios; mean over seeds. Frontier: the concave hull of the DP's Lagrangian policies (true "
                       "state, t and jump flag: a bound for every policy up to the grid error), an expectation over "
                       "the initial-state distribution. Gap = reward lost / |frontier reward|. Gap to the DP, same "
                       f"scenarios: against the mean return of {display_name(DP_REFERENCE)} on the row's own "
                       "scenarios (the sample's difference from the expectation removed). Avoidable: steps above "
                       "T_hard in scenarios that some controller can keep below it (DP). The DP leaves out eq. 15 "
                       f"(at most {bound:g} per episode). A negative reward lost is within that bound or the grid "
                       "error.")


def figure_gap(table: Table):
    """Each evaluated controller's reward lost against the DP on the same scenarios (% of |DP reward|,
    log axis), best first; dark bars: no avoidable step above T_hard, light: some; None if none is known."""
    num = table.numeric
    num = num[(num["mode"] == "eval") & np.isfinite(num["gap_dp_same_pct"].astype(np.float64))
              & (num["algo"] != DP_REFERENCE)].sort_values("gap_dp_same_pct")
    if num.empty:
        return None
    plt = pyplot()
    raw = num["gap_dp_same_pct"].to_numpy(np.float64)
    gap = np.maximum(raw, 0.1)  # a log axis: rows better than the DP (clairvoyant ones) drawn at 0.1 %, labelled
    avoid = num["avoidable_per_episode"].to_numpy(np.float64)
    with plt.rc_context(RC):
        fig, ax = plt.subplots(figsize=(8.0, 0.9 + 0.24 * len(num)))
        y = np.arange(len(num))[::-1]
        for yi, g, r, a, name in zip(y, gap, raw, avoid, num["algo"], strict=True):
            ax.text(g * 1.1, yi, f"{r:.1f} %", va="center", fontsize=6)
            safe = np.isfinite(a) and a == 0
            c, _, _ = DP_STYLE.get(name, (color(name.split(" [", 1)[0].split("+", 1)[0]), "D", 7))
            ax.barh(yi, g, color=c, alpha=1.0 if safe else 0.35, edgecolor="k", lw=0.4,
                    hatch=None if safe or not np.isfinite(a) else "//")
        ax.axvline(5.0, ls="--", color="#777777", lw=1, label="5 % target")
        ax.set_yticks(y)
        ax.set_yticklabels([display_name(a) for a in num["algo"]], fontsize=7)
        ax.set_xscale("log")
        ax.set_xlim(0.05, float(gap.max()) * 4)
        ax.set_xlabel("reward lost against the DP on the same scenarios [% of |DP reward|]")
        ax.set_title("Distance to the optimum\n(solid: 0 avoidable steps above T_hard; hatched: some; pale: unknown)",
                     fontsize=8)
        ax.legend(loc="upper right", fontsize=7)  # the shortest bars are at the top: the longest ones' labels stay free
        fig.tight_layout()
    return fig


def write_frontier(study: Study, summaries: Mapping[str, Mapping], out_dir: str | Path,
                   table: Table | None = None) -> dict[str, list[Path]]:
    """``{"figure_frontier": paths}`` of the study's frontiers with its algorithms, and with the distance
    ``table`` ``"figure_gap"`` (each controller's reward lost against the DP on the same scenarios)."""
    algos = {m: algo_points(study, m) for m in summaries}
    fig = figure_frontier({m: points_of(s) for m, s in summaries.items()}, cost_limit=study.cost_limit, algos=algos)
    out = {"figure_frontier": save_figure(fig, out_dir, "figure_frontier")}
    pyplot().close(fig)
    gap = figure_gap(table) if table is not None else None
    if gap is not None:
        out["figure_gap"] = save_figure(gap, out_dir, "figure_gap")
        pyplot().close(gap)
    return out
