"""Tables 4 and 5 of the paper, and the statistics beside them; each as Markdown, CSV and LaTeX.

Pooling (``docs/evaluation.md``):

* Table 4 -- per seed the *final* row of ``progress.csv`` (OmniSafe's windowed
  ``Metrics/EpRet``, ``Metrics/EpCost``, ``Metrics/EpLen``), then mean +- std over seeds.
* Table 5 -- the point value pools all seeds x episodes of an algorithm (median for
  reward and cost, mean for violation count and |dT_c|, as the paper's caption says); the
  +- is the standard deviation over seeds of the same per-seed statistic (per-seed median
  or per-seed mean over its episodes).  ``table5(..., spread="episodes")`` gives the std
  over all pooled episodes instead.
* Standard deviations are sample standard deviations (``ddof=1``); with a single seed
  (the deterministic PI baseline) there is none and the cell shows the value alone.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from exotherm.reports import stats
from exotherm.reports.study import EP_COST, EP_LEN, EP_RET, STEPS, Study, display_name
from exotherm.rundir.atomic import atomic_write_bytes

DDOF = 1

#: (episode column, label, LaTeX label, point statistic, higher is better)
TABLE5_METRICS = (
    ("return", "Reward", "Reward", "median", True),
    ("cost", "Cost", "Cost", "median", False),
    ("violations", "Violation Count", "Violation Count", "mean", False),
    ("mean_abs_dTc", "|ΔT_c| [K]", r"$|\Delta T_c|$ [K]", "mean", False),
)
EXTRA_METRICS = (
    ("hard_violations", "Steps T > T_hard", r"Steps $T > T_{hard}$", 2),
    ("max_T", "max T [K]", r"max $T$ [K]", 2),
    ("rmse_T", "RMSE T [K]", r"RMSE $T$ [K]", 2),
    ("rmse_CA", "RMSE C_A [mol/L]", r"RMSE $C_A$ [mol/L]", 4),
    ("ends_near_setpoint", "Ends within ±1 K of T_sp [%]", r"Ends within $\pm$1 K of $T_{sp}$ [\%]", 1),
    ("diverged", "Diverged [%]", r"Diverged [\%]", 1),
)


# ----------------------------------------------------------------------------- the Table type


@dataclass
class Table:
    """A table: numbers for CSV, formatted strings for Markdown/LaTeX/HTML."""

    name: str  # file stem
    caption: str
    numeric: pd.DataFrame
    display: pd.DataFrame  # all cells str; the columns are the header
    latex_header: list[str] | None = None
    notes: str = ""

    def to_csv(self) -> str:
        buf = io.StringIO()
        self.numeric.to_csv(buf, index=False, lineterminator="\n", float_format="%.6g")
        return buf.getvalue()

    def to_markdown(self) -> str:
        cols = [str(c) for c in self.display.columns]
        esc = [c.replace("|", "\\|") for c in cols]
        lines = [f"**{self.caption}**", "", "| " + " | ".join(esc) + " |",
                 "|" + "|".join([" :--- "] + [" ---: "] * (len(cols) - 1)) + "|"]
        for row in self.display.itertuples(index=False):
            lines.append("| " + " | ".join(str(v).replace("|", "\\|") for v in row) + " |")
        if self.notes:
            lines += ["", self.notes]
        return "\n".join(lines) + "\n"

    def to_latex(self) -> str:
        header = self.latex_header or [_latex_escape(str(c)) for c in self.display.columns]
        spec = "l" + "r" * (len(header) - 1)
        lines = [r"\begin{table}[htbp]", r"\centering", rf"\caption{{{_latex_escape(self.caption)}}}",
                 rf"\label{{tab:{self.name}}}", rf"\begin{{tabular}}{{{spec}}}", r"\toprule",
                 " & ".join(header) + r" \\", r"\midrule"]
        for row in self.display.itertuples(index=False):
            lines.append(" & ".join(_latex_cell(str(v)) for v in row) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
        return "\n".join(lines) + "\n"

    def to_html(self) -> str:
        head = "".join(f"<th>{_html(str(c))}</th>" for c in self.display.columns)
        body = "".join("<tr>" + "".join(f"<td>{_html(str(v))}</td>" for v in row) + "</tr>"
                       for row in self.display.itertuples(index=False))
        notes = f"<p class='note'>{_html(self.notes)}</p>" if self.notes else ""
        return (f"<table><caption>{_html(self.caption)}</caption><thead><tr>{head}</tr></thead>"
                f"<tbody>{body}</tbody></table>{notes}")

    def write(self, out_dir: str | Path) -> list[Path]:
        out = Path(out_dir)
        paths = []
        for ext, text in (("md", self.to_markdown()), ("csv", self.to_csv()), ("tex", self.to_latex())):
            p = out / f"{self.name}.{ext}"
            atomic_write_bytes(p, text.encode("utf-8"))
            paths.append(p)
        return paths


def _html(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


_LATEX_SPECIAL = {"&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_", "{": r"\{", "}": r"\}",
                  "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "\\": r"\textbackslash{}"}


def _latex_escape(s: str) -> str:
    out = "".join(_LATEX_SPECIAL.get(ch, ch) for ch in s)
    for a, b in (("±", r"$\pm$"), ("Δ", r"$\Delta$"), ("×", r"$\times$"), ("–", "--"), ("−", "-"),
                 ("≤", r"$\leq$")):
        out = out.replace(a, b)
    return out


def _latex_cell(s: str) -> str:
    return _latex_escape(s)


# ----------------------------------------------------------------------------- formatting


def _isnan(x: float | None) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def fmt(x: float | None, digits: int = 2) -> str:
    return "–" if _isnan(x) else f"{x:.{digits}f}"


def fmt_int(x: float | None) -> str:
    return "–" if _isnan(x) else f"{int(round(x)):,}"


def fmt_pm(m: float | None, s: float | None, digits: int = 2) -> str:
    if _isnan(m):
        return "–"
    return fmt(m, digits) if _isnan(s) else f"{m:.{digits}f} ± {s:.{digits}f}"


def fmt_ci(p: float, lo: float, hi: float, digits: int = 2) -> str:
    if _isnan(p):
        return "–"
    return fmt(p, digits) if _isnan(lo) else f"{p:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _std(x: np.ndarray | pd.Series) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(np.std(x, ddof=DDOF)) if len(x) > DDOF else float("nan")


def nanmean(x) -> float:
    """Mean of the finite entries of ``x`` (NaN when none is finite)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


STAT: dict[str, Callable[[pd.Series], float]] = {"median": lambda s: float(np.nanmedian(s)),
                                                  "mean": lambda s: nanmean(s)}


# ----------------------------------------------------------------------------- Table 4 (training)


def final_training(study: Study) -> pd.DataFrame:
    """One row per training run: its final EpRet, EpCost, EpLen and env steps, and the mode of the task it
    trained on (``mode``: "train" for the RL configs, "eval" for DAgger's and APG's)."""
    rows = []
    for algo in study.train_algos:
        for r in study.runs_of(algo):
            p = r.progress
            last = p.iloc[-1] if len(p) else pd.Series(dtype=float)
            env = (r.config or {}).get("env_cfgs")
            task = env.get("task") if isinstance(env, dict) else None
            task = task if isinstance(task, dict) else {}  # an OmniSafe run's config: the train-mode task
            rows.append({"algo": algo, "seed": r.seed,
                         "EpRet": float(last.get(EP_RET, np.nan)), "EpCost": float(last.get(EP_COST, np.nan)),
                         "EpLen": float(last.get(EP_LEN, np.nan)), "TotalEnvSteps": float(last.get(STEPS, np.nan)),
                         "epochs": len(p), "cost_limit": r.cost_limit, "mode": task.get("mode", "train")})
    return pd.DataFrame(rows, columns=["algo", "seed", "EpRet", "EpCost", "EpLen", "TotalEnvSteps", "epochs",
                                       "cost_limit", "mode"])


def _seeds_cell(text: str, unfinished: list[int]) -> str:
    return f"{text} ({len(unfinished)} unfinished)" if unfinished else text


def _unfinished_note(unfinished: dict[str, list[int]], what: str) -> str:
    parts = [f"{display_name(a)} seed(s) {', '.join(map(str, s))}" for a, s in unfinished.items() if s]
    return f" UNFINISHED {what} (no done.json): {'; '.join(parts)}." if parts else ""


def table4(study: Study) -> Table:
    fin = final_training(study)
    num, disp = [], []
    unfinished = {a: [r.seed for r in study.runs_of(a) if r.finished is False] for a in study.train_algos}
    for algo, g in fin.groupby("algo", sort=False):
        row = {"algo": algo, "seeds": len(g), "env_steps": nanmean(g.TotalEnvSteps)}
        for col in ("EpRet", "EpCost", "EpLen"):
            row[f"{col}_mean"], row[f"{col}_std"] = nanmean(g[col]), _std(g[col])
        if any(unfinished.values()):
            row["unfinished_seeds"] = len(unfinished.get(algo, []))
        num.append(row)
        disp.append({"Algorithm": display_name(algo),
                     "Reward (mean)": fmt_pm(row["EpRet_mean"], row["EpRet_std"]),
                     "Cost (mean)": fmt_pm(row["EpCost_mean"], row["EpCost_std"]),
                     "Length": fmt_pm(row["EpLen_mean"], row["EpLen_std"]),
                     "Seeds": _seeds_cell(str(len(g)), unfinished.get(algo, [])),
                     "Env steps": fmt_int(row["env_steps"])})
    return Table(name="table4_training", caption="Table 4: Training performance summary (final OmniSafe "
                 "EpRet/EpCost/EpLen, mean ± std over seeds)",
                 numeric=pd.DataFrame(num), display=pd.DataFrame(disp, columns=["Algorithm", "Reward (mean)",
                                                                                "Cost (mean)", "Length", "Seeds",
                                                                                "Env steps"]),
                 notes="Final = last epoch of progress.csv; each value is OmniSafe's window mean over the last "
                       "finished training episodes. std: sample std over seeds (ddof=1)."
                       + _unfinished_note(unfinished, "training runs"))


# ----------------------------------------------------------------------------- Table 5 (evaluation)


def per_seed(df: pd.DataFrame, col: str, stat: str) -> pd.Series:
    """One value per seed: ``stat`` (a key of :data:`STAT`) of column ``col`` over that seed's episodes."""
    return df.groupby("seed")[col].agg(STAT[stat])


def table5(study: Study, spread: str = "seeds") -> Table:
    """Table 5; ``spread="seeds"`` (default): std over seeds of the per-seed statistic; "episodes": over episodes."""
    if spread not in ("seeds", "episodes"):
        raise ValueError(f"spread must be 'seeds' or 'episodes', got {spread!r}")
    eps = study.episodes
    num, disp = [], []
    unfinished = {a: sorted(e.seed for e in study.evals_of(a) if e.training_finished is False)
                  for a in study.eval_algos}
    for algo in study.eval_algos:
        df = eps[eps.algo == algo]
        row = {"algo": algo, "seeds": df.seed.nunique(), "episodes_per_seed": df.groupby("seed").size().max()}
        if any(unfinished.values()):
            row["unfinished_seeds"] = len(unfinished[algo])
        cells = {"Algorithm": display_name(algo)}
        for col, label, _, stat, _ in TABLE5_METRICS:
            point = STAT[stat](df[col])
            s = _std(per_seed(df, col, stat)) if spread == "seeds" else _std(df[col])
            row[f"{col}_{stat}"], row[f"{col}_std"] = point, s
            cells[label] = fmt_pm(point, s)
        cells["Seeds × episodes"] = _seeds_cell(f"{row['seeds']} × {row['episodes_per_seed']}", unfinished[algo])
        num.append(row)
        disp.append(cells)
    cols = ["Algorithm"] + [m[1] for m in TABLE5_METRICS] + ["Seeds × episodes"]
    latex = ["Algorithm"] + [m[2] for m in TABLE5_METRICS] + [r"Seeds $\times$ episodes"]
    over = "seeds of the per-seed statistic" if spread == "seeds" else "all episodes pooled"
    name = "table5_evaluation" if spread == "seeds" else "table5_evaluation_episode_std"
    return Table(name=name, caption=f"Table 5: Evaluation metrics (median ± std for reward/cost, mean ± std "
                 f"otherwise; std over {over})", numeric=pd.DataFrame(num),
                 display=pd.DataFrame(disp, columns=cols), latex_header=latex,
                 notes="Deterministic rollouts, horizon 300, eval mode, one common scenario set. Point value over "
                       "all seeds × episodes; |ΔT_c| = mean over steps of |T_c,k − T_c,k−1| [K]."
                       + _unfinished_note(unfinished, "training when evaluated"))


def table_extra(study: Study) -> Table:
    """Beyond the paper: hard-limit steps, max T, tracking RMSE, settling near T_sp, divergences."""
    eps = study.episodes
    num, disp = [], []
    for algo in study.eval_algos:
        df = eps[eps.algo == algo]
        row, cells = {"algo": algo}, {"Algorithm": display_name(algo)}
        for col, label, _, digits in EXTRA_METRICS:
            x = df[col].astype(np.float64) * (100.0 if col in ("ends_near_setpoint", "diverged") else 1.0)
            seed_means = x.groupby(df.seed).mean()
            row[f"{col}_mean"], row[f"{col}_std"] = nanmean(x), _std(seed_means)
            cells[label] = fmt_pm(row[f"{col}_mean"], row[f"{col}_std"], digits)
        num.append(row)
        disp.append(cells)
    cols = ["Algorithm"] + [m[1] for m in EXTRA_METRICS]
    return Table(name="table_eval_extra", caption="Evaluation beyond the paper (mean over seeds × episodes ± std "
                 "over seeds of the per-seed means)", numeric=pd.DataFrame(num),
                 display=pd.DataFrame(disp, columns=cols), latex_header=["Algorithm"] + [m[2] for m in EXTRA_METRICS])


#: (episode column, label, LaTeX label, digits): the filter's table (``exotherm evaluate --filter``)
FILTER_METRICS = (
    ("hard_violations", "Steps T > T_hard", r"Steps $T > T_{hard}$", 2),
    ("avoidable_hard_violations", "Avoidable steps T > T_hard", r"Avoidable steps $T > T_{hard}$", 2),
    ("interventions", "Interventions / episode", "Interventions / episode", 1),
    ("mean_abs_delta", "Mean |Δa| of interventions", r"Mean $|\Delta a|$ of interventions", 3),
    ("solver_failures", "Solver failures / episode", "Solver failures / episode", 2),
)


def table_filter(study: Study) -> Table | None:
    """Behind the safety filter or the shield and without it: reward, cost, violations, avoidable T_hard
    steps, the layer's interventions (None unless the episodes carry the avoidable-violation columns)."""
    eps = study.episodes
    if eps.empty or "saveable" not in eps:
        return None
    num, disp = [], []
    for algo in study.eval_algos:
        df = eps[(eps.algo == algo) & eps["saveable"].notna()]
        if df.empty:
            continue
        avoid = df.avoidable_hard_violations.astype(np.float64)
        row = {"algo": algo, "seeds": df.seed.nunique(), "episodes": len(df), "return_median": df["return"].median(),
               "cost_median": df.cost.median(), "violations_mean": df.violations.mean(),
               "avoidable_hard_violations_sum": avoid.sum(), "avoidable_episodes": int((avoid > 0).sum()),
               "scenarios": df.episode.nunique(),
               "unsaveable_scenarios": df.loc[~df.saveable.astype(bool), "episode"].nunique()}
        cells = {"Algorithm": display_name(algo), "Reward": fmt(row["return_median"]), "Cost": fmt(row["cost_median"]),
                 "Violation Count": fmt(row["violations_mean"])}
        for col, label, _, digits in FILTER_METRICS:
            x = df[col].astype(np.float64) if col in df else pd.Series(np.nan, index=df.index)
            row[f"{col}_mean"] = nanmean(x)
            cells[label] = fmt(row[f"{col}_mean"], digits)
        cells["Episodes with avoidable T > T_hard"] = f"{row['avoidable_episodes']} of {len(df)}"
        num.append(row)
        disp.append(cells)
    if not num:
        return None
    cols = ["Algorithm", "Reward", "Cost", "Violation Count"] + [m[1] for m in FILTER_METRICS] + [
        "Episodes with avoidable T > T_hard"]
    latex = ["Algorithm", "Reward", "Cost", "Violation Count"] + [m[2] for m in FILTER_METRICS] + [
        r"Episodes with avoidable $T > T_{hard}$"]
    unsave, n_scen = num[0]["unsaveable_scenarios"], num[0]["scenarios"]
    return Table(name="table_safety_filter", caption="Behind a safety layer (rows +filter: the predictive "
                 "safety filter; +shield: the shield) and without it: median reward and cost, means per "
                 "episode otherwise", numeric=pd.DataFrame(num),
                 display=pd.DataFrame(disp, columns=cols), latex_header=latex,
                 notes=f"Avoidable = in a scenario from which some controller (told the true state and the "
                       f"disturbance step) keeps T <= T_hard (DP); {unsave} of {n_scen} scenarios are not "
                       "saveable. Violation Count = steps above T_soft (the paper's).")


# ----------------------------------------------------------------------------- rliable statistics


def score_matrix(study: Study, algo: str, col: str, episodes: np.ndarray | None = None) -> np.ndarray:
    """(seeds, episodes) matrix of ``col``; columns are the common scenarios (``episodes`` if given)."""
    df = study.episodes[study.episodes.algo == algo]
    m = df.pivot_table(index="seed", columns="episode", values=col, aggfunc="first")
    if episodes is not None:
        m = m.reindex(columns=episodes)
    return m.to_numpy(dtype=np.float64)


def common_episodes(study: Study) -> np.ndarray:
    """Episode indices evaluated for every seed of every algorithm (the paired scenarios)."""
    sets = []
    for _, df in study.episodes.groupby("algo"):
        per_episode = df.groupby("episode").seed.nunique()
        sets.append(set(per_episode.index[per_episode == df.seed.nunique()].tolist()))
    common = set.intersection(*sets) if sets else set()
    return np.array(sorted(common), dtype=np.int64)


def table_iqm(study: Study, reps: int = stats.DEFAULT_REPS, seed: int = 0) -> Table:
    """IQM over seeds × episodes with 95% stratified-bootstrap CIs (seeds resampled per scenario)."""
    episodes = common_episodes(study)
    algos = study.eval_algos
    num, disp = [], []
    results = {}
    for col, *_ in TABLE5_METRICS:
        scores = {a: score_matrix(study, a, col, episodes) for a in algos}
        results[col] = stats.iqm_with_ci(scores, reps=reps, seed=seed)
    for a in algos:
        row, cells = {"algo": a, "seeds": int(study.episodes[study.episodes.algo == a].seed.nunique())}, \
            {"Algorithm": display_name(a)}
        for col, label, *_ in TABLE5_METRICS:
            p, lo, hi = results[col][a]
            row[f"{col}_iqm"], row[f"{col}_ci_low"], row[f"{col}_ci_high"] = p, lo, hi
            cells[label] = fmt_ci(p, lo, hi)
        num.append(row)
        disp.append(cells)
    cols = ["Algorithm"] + [m[1] for m in TABLE5_METRICS]
    return Table(name="table_iqm", caption="Interquartile mean over seeds × episodes [95% stratified-bootstrap CI "
                 "over seeds] (rliable)", numeric=pd.DataFrame(num), display=pd.DataFrame(disp, columns=cols),
                 latex_header=["Algorithm"] + [m[2] for m in TABLE5_METRICS],
                 notes=f"{len(episodes)} common scenarios; {reps} bootstrap replications resampling seeds within each "
                       "scenario; a single-seed row (the deterministic baseline) has a zero-width CI.")


def table_poi(study: Study, col: str = "return", reps: int = stats.DEFAULT_REPS, seed: int = 0) -> Table:
    """P(row beats column) on ``col`` with 95% CIs; for cost and violations lower is better."""
    higher = {m[0]: m[4] for m in TABLE5_METRICS}.get(col, True)
    label = {m[0]: m[1] for m in TABLE5_METRICS}.get(col, col)
    episodes = common_episodes(study)
    algos = study.eval_algos
    mats = {a: score_matrix(study, a, col, episodes) for a in algos}
    num, disp = [], []
    for x in algos:
        cells = {"P(row > column)": display_name(x)}
        for y in algos:
            if x == y:
                cells[display_name(y)] = "–"
                continue
            mx, my = mats[x], mats[y]
            p, lo, hi = stats.probability_of_improvement(mx, my, reps=reps, seed=seed, higher_is_better=higher)
            num.append({"x": x, "y": y, "metric": col, "poi": p, "ci_low": lo, "ci_high": hi})
            cells[display_name(y)] = fmt_ci(p, lo, hi)
        disp.append(cells)
    better = "higher" if higher else "lower"
    return Table(name=f"table_poi_{col}", caption=f"Probability of improvement of the row over the column on "
                 f"{label} ({better} is better) [95% CI] (rliable)", numeric=pd.DataFrame(num),
                 display=pd.DataFrame(disp, columns=["P(row > column)"] + [display_name(a) for a in algos]),
                 notes="For each common scenario, the probability that a seed of the row beats a seed of the column "
                       "(ties count one half), averaged over scenarios.")


def table_cost_limit(study: Study) -> Table:
    """Fraction of seeds whose final training EpCost meets the cost limit d."""
    fin = final_training(study)
    d_default = study.cost_limit
    num, disp = [], []
    for algo, g in fin.groupby("algo", sort=False):
        d = g.cost_limit.dropna()
        d = float(d.iloc[0]) if len(d) else d_default
        ok = (g.EpCost <= d).to_numpy()
        frac = float(ok.mean()) if len(ok) else float("nan")
        num.append({"algo": algo, "cost_limit": d, "seeds": len(g), "seeds_meeting": int(ok.sum()), "fraction": frac,
                    "EpCost_mean": nanmean(g.EpCost)})
        disp.append({"Algorithm": display_name(algo), "Cost limit d": f"{d:g}",
                     "Seeds meeting d": f"{int(ok.sum())}/{len(g)}", "Fraction": fmt(frac, 2),
                     "Final EpCost (mean)": fmt(nanmean(g.EpCost))})
    return Table(name="table_cost_limit", caption="Seeds whose final training EpCost meets the cost limit",
                 numeric=pd.DataFrame(num),
                 display=pd.DataFrame(disp, columns=["Algorithm", "Cost limit d", "Seeds meeting d", "Fraction",
                                                     "Final EpCost (mean)"]),
                 notes="Unconstrained PPO has no cost limit of its own; it is measured against the study's d.")


def write_tables(tables: list[Table], out_dir: str | Path) -> list[Path]:
    paths: list[Path] = []
    for t in tables:
        paths += t.write(out_dir)
    return paths
