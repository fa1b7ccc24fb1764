"""``exotherm report RUNS_DIR -o REPORT_DIR``: one self-contained HTML page of a study.

Writes to REPORT_DIR every table (``.md``, ``.csv``, ``.tex``), every figure (``.png``,
``.pdf``) and ``report.html``: the tables, the figures embedded as base64 PNG (so the
page opens offline, no external resources), the resolved configs, the seeds, the
package versions and the measured wall times of training and evaluation.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml
from tqdm.auto import tqdm

from exotherm.reports import figures as figs
from exotherm.reports import robustness, stats
from exotherm.reports import tables as tabs
from exotherm.reports.claims import claims_tables
from exotherm.reports.frontier import load_frontiers, table_frontier, write_frontier
from exotherm.reports.per_step import table_per_step
from exotherm.reports.study import Study, display_name, load_study
from exotherm.rundir import layout
from exotherm.rundir.atomic import atomic_write_bytes, check_writable_dir
from exotherm.rundir.versions import eval_versions as current_versions

REPORT_FILE = "report.html"

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.4}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:1em 0;font-size:.88em}caption{text-align:left;font-weight:600;
padding:.3em 0}th,td{border-bottom:1px solid #ddd;padding:.25em .6em;text-align:right}
th:first-child,td:first-child{text-align:left}thead th{border-bottom:2px solid #444}
img{max-width:100%;height:auto}pre{background:#f6f6f6;padding:.6em;overflow:auto;font-size:.8em}
.note{color:#555;font-size:.85em;margin-top:-.5em}details{margin:.4em 0}summary{cursor:pointer}
"""


def all_tables(study: Study, reps: int = stats.DEFAULT_REPS) -> list[tabs.Table]:
    """Every table the study's data allow (training tables need runs, evaluation tables need evaluations;
    the paper's claims where its algorithms are present)."""
    out: list[tabs.Table] = []
    if study.train:
        out += [tabs.table4(study), tabs.table_cost_limit(study)]
    if not study.episodes.empty:
        out += [tabs.table5(study), tabs.table5(study, spread="episodes"), tabs.table_extra(study)]
        filt = tabs.table_filter(study)
        out += [filt] if filt is not None else []
        if len(tabs.common_episodes(study)):
            out += [tabs.table_iqm(study, reps=reps), tabs.table_poi(study, "return", reps=reps),
                    tabs.table_poi(study, "cost", reps=reps)]
    per_step = table_per_step(study) if study.train or not study.episodes.empty else None
    if per_step is not None:
        out.append(per_step)
    claims = claims_tables(study)
    return out + (list(claims) if claims is not None else [])



@dataclass
class ReportResult:
    html: Path
    tables: list[Path]
    figures: list[Path]
    wall_s: float

    def summary(self) -> str:
        return (f"report: {self.html}\n  {len(self.tables)} table files, {len(self.figures)} figure files, "
                f"{self.wall_s:.1f} s")


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"></figure>'


def _pre(text: str) -> str:
    return f"<pre>{html.escape(text)}</pre>"


def _wall_times(study: Study) -> list[dict]:
    rows = []
    for algo in study.algos:
        runs = study.runs_of(algo)
        train = []
        for r in runs:
            p = r.progress
            if "Time/Total" in p and len(p):
                train.append(float(p["Time/Total"].iloc[-1]))
            elif "Time/Epoch" in p and len(p):
                train.append(float(p["Time/Epoch"].sum()))
        evals = study.evals_of(algo)
        groups = {}
        for e in evals:
            if "rollout_wall_s_group" in e.meta:
                groups[(e.meta.get("group_seeds"), round(e.meta["rollout_wall_s_group"], 6))] = \
                    e.meta["rollout_wall_s_group"]
        rows.append({"algo": algo, "train_runs": len(runs),
                     "train_wall_s_per_run": (sum(train) / len(train)) if train else None,
                     "train_wall_s_max": max(train) if train else None,
                     "eval_seeds": len(evals), "eval_rollout_wall_s": sum(groups.values()) if groups else None})
    return rows


def _fmt_s(x: float | None) -> str:
    return "–" if x is None else f"{x:,.1f}"


def _what_the_figures_show(study: Study, oracle: dict, t_front: tabs.Table | None) -> list[str]:
    """A few lines of numbers that the figures show, for the top of the page."""
    out = []
    for mode, s in oracle.items():
        sols = s.get("solutions", {})
        if "cost" in sols and "reward" in sols:
            out.append(f"{mode} mode, DP optimum: min E[C] = {sols['cost']['expected_cost']:.1f}; max E[R] = "
                       f"{sols['reward']['expected_reward']:.1f} (at E[C] = {sols['reward']['expected_cost']:.1f}).")
        if mode == "train" and s.get("reward_at_cost_limit") is not None:
            out.append(f"train mode: the best E[R] of any policy with E[C] <= {s['cost_limit']:g} is "
                       f"{s['reward_at_cost_limit']:.1f}.")
    if t_front is not None:
        num = t_front.numeric
        learned = num[[not study.is_baseline(a) for a in num.algo]]  # not PI, DP or NMPC references
        for mode, g in learned.groupby("mode", sort=False):
            if len(g) and g.gap_pct.notna().any():
                best = g.loc[g.gap_pct.idxmin()]
                out.append(f"{mode} mode: the learned controller closest to the frontier is {display_name(best.algo)}, "
                           f"{best.gap_pct:.1f}% of the frontier's reward below it at its own cost ({best.cost:.1f}).")
    return out


def build_report(runs_dir: str | Path, out_dir: str | Path, reps: int = stats.DEFAULT_REPS,
                 progress: bool = True, stage_times: Sequence[tuple[str, float | None, str]] = ()) -> ReportResult:
    """Tables, figures and ``report.html`` of every run and evaluation below ``runs_dir``.

    ``stage_times``: ``(stage, wall seconds, note)`` rows of the pipeline that produced the
    runs (``exotherm reproduce`` passes its train/evaluate/report stages), shown with the
    measured wall times.
    """
    t0 = time.perf_counter()
    out = check_writable_dir(out_dir, "report folder")
    study = load_study(runs_dir)
    bar = tqdm(total=3, desc="report", disable=not progress)
    bar.set_postfix_str("tables")
    tables = all_tables(study, reps=reps)
    oracle = load_frontiers(study.root)
    t_front = table_frontier(study, oracle) if oracle else None
    if t_front is not None:
        tables.insert(0, t_front)
    robust_dir = study.root / layout.ROBUSTNESS_DIR  # `exotherm robustness` beside the runs
    robust_table = robustness.table(robust_dir) if robustness.is_robustness_dir(robust_dir) else None
    if robust_table is not None:
        tables.append(robust_table)
    table_files = tabs.write_tables(tables, out)
    bar.update(1)
    bar.set_postfix_str("figures")
    fig_files = {}
    if oracle:
        fig_files.update(write_frontier(study, oracle, out, t_front))
    fig_files.update(figs.write_figures(study, out))
    if robust_table is not None:
        fig_files.update(robustness.figures(robust_dir, out))
    bar.update(1)
    bar.set_postfix_str("html")
    parts = [f"<h1>exotherm study report</h1><p>Runs: <code>{html.escape(str(study.root))}</code>. Generated "
             f"{_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}.</p>"]
    parts.append("<h2>Contents</h2><ul>" + "".join(
        f"<li><a href='#{t.name}'>{html.escape(t.caption)}</a></li>" for t in tables)
        + "".join(f"<li><a href='#{k}'>{k}</a></li>" for k in fig_files) + "</ul>")
    # overview
    eps = study.episodes
    rows = []
    for a in study.algos:
        tr = study.runs_of(a)
        ev = eps[eps.algo == a] if not eps.empty else eps
        steps = [float(r.progress["TotalEnvSteps"].iloc[-1]) for r in tr
                 if "TotalEnvSteps" in r.progress and len(r.progress)]
        rows.append(f"<tr><td>{html.escape(display_name(a))}</td><td>{len(tr)}</td>"
                    f"<td>{html.escape(', '.join(str(r.seed) for r in tr)) or '–'}</td>"
                    f"<td>{int(max(steps)) if steps else '–'}</td>"
                    f"<td>{ev.seed.nunique() if len(ev) else 0}</td>"
                    f"<td>{ev.groupby('seed').size().max() if len(ev) else 0}</td></tr>")
    eval_seed = ", ".join(str(s) for s in sorted(eps.eval_seed.unique())) if not eps.empty else "–"
    parts.append("<h2>Overview</h2><table><thead><tr><th>Algorithm</th><th>Training runs</th><th>Training seeds"
                 "</th><th>Env steps</th><th>Evaluated seeds</th><th>Episodes per seed</th></tr></thead><tbody>"
                 + "".join(rows) + f"</tbody></table><p>Evaluation seed (the common scenario set): "
                 f"<b>{html.escape(eval_seed)}</b>; cost limit d = {study.cost_limit:g}. Protocol and statistics: "
                 "see docs/evaluation.md.</p>")
    parts.append("<h2>Figures</h2>")
    lines = _what_the_figures_show(study, oracle, t_front)
    if lines:
        parts.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in lines) + "</ul>")
    captions = {"figure_frontier": "The DP oracle's reward-cost frontier (exact optimum on a grid; a policy seeing "
                "the true state, t and the jump flag: a bound for every policy) in train mode (the CMDP the "
                "algorithms train on) and eval mode (the protocol's task); each algorithm's seeds as dots, mean as a "
                "diamond (train: final EpCost/EpRet; eval: mean episode cost/reward). Symmetric-log axes.",
                "figure_gap": "Each evaluated controller's mean reward lost against the DP's reward-optimal policy on "
                "the same scenarios (% of its |reward|, log axis), best first; solid bars: no avoidable step above "
                "T_hard (the DP's per-scenario verdict), hatched: some, pale without a verdict.",
                "figure1_training": "Figure 1: training EpRet, EpCost and EpLen (moving average of 100 epochs per "
                "seed, mean ± std over seeds; cost limit dashed) and the reward–cost trade-off of the final "
                "training values (one point per seed, diamond: mean).",
                "figure2_evaluation": "Figure 2: closed-loop evaluation -- C_A, T and T_c (Gaussian-smoothed, "
                "σ = 3) over time, median across seeds × episodes with the 25-75 % quantile band shaded, setpoints "
                "dashed, unsafe range T > T_soft hatched, T_hard dash-dotted, disturbance window grey; and the "
                "cumulative reward per episode."}
    robust_caption = ("Robustness (exotherm robustness, docs/evaluation.md): every controller, built for the nominal "
                      "plant, on a perturbed plant; mean violations per episode and median return vs the perturbation "
                      "(one line per controller), or heat maps of a two-axis grid.")
    for k, paths in fig_files.items():
        png = [p for p in paths if p.suffix == ".png"][0]
        cap = robust_caption if k.startswith("robustness_") else captions.get(k, k)
        parts.append(f"<div id='{k}'>{_img(png, k)}<p class='note'>{html.escape(cap)}</p></div>")
    parts.append("<h2>Tables</h2>")
    for t in tables:
        parts.append(f"<div id='{t.name}'>{t.to_html()}</div>")
    # wall times
    wt = _wall_times(study)
    parts.append("<h2>Measured wall times</h2><table><thead><tr><th>Algorithm</th><th>Training runs</th>"
                 "<th>Training wall time per run [s]</th><th>max [s]</th><th>Evaluated seeds</th>"
                 "<th>Evaluation rollout [s]</th></tr></thead><tbody>" + "".join(
                     f"<tr><td>{html.escape(display_name(r['algo']))}</td><td>{r['train_runs']}</td>"
                     f"<td>{_fmt_s(r['train_wall_s_per_run'])}</td><td>{_fmt_s(r['train_wall_s_max'])}</td>"
                     f"<td>{r['eval_seeds']}</td><td>{_fmt_s(r['eval_rollout_wall_s'])}</td></tr>" for r in wt)
                 + "</tbody></table><p class='note'>Training: the last Time/Total of progress.csv (seeds trained "
                 "together share it). Evaluation: the jitted rollout of all seeds of an algorithm together, "
                 "compilation included.</p>")
    if stage_times:  # hook for exotherm reproduce: the wall time of each stage of the pipeline
        parts.append("<h3>Pipeline stages</h3><table><thead><tr><th>Stage</th><th>Wall time [s]</th><th>Note</th>"
                     "</tr></thead><tbody>" + "".join(
                         f"<tr><td>{html.escape(str(k))}</td><td>{_fmt_s(v)}</td><td>{html.escape(str(n))}</td></tr>"
                         for k, v, n in stage_times) + "</tbody></table>")
    # configs, seeds and versions
    parts.append("<h2>Configurations</h2>")
    for a in study.train_algos:
        runs = study.runs_of(a)
        cfg = dict(runs[0].config)
        parts.append(f"<details><summary>{html.escape(display_name(a))}: config.yaml of seed {runs[0].seed} "
                     f"(seeds {html.escape(', '.join(str(r.seed) for r in runs))} differ only in 'seed')"
                     f"</summary>{_pre(yaml.safe_dump(cfg, sort_keys=False))}</details>")
    for e in study.evals:
        if e.baseline:
            meta = {k: e.meta.get(k) for k in ("algo", "policy", "eval_seed", "episodes", "horizon", "task")}
            parts.append(f"<details><summary>{html.escape(display_name(e.algo))}: evaluation settings</summary>"
                         f"{_pre(yaml.safe_dump(meta, sort_keys=False))}</details>")
    parts.append("<h2>Versions</h2>")
    seen = {}
    for r in study.train:
        v = r.meta.get("versions")
        if v:
            seen.setdefault(json.dumps(v, sort_keys=True), []).append(f"{r.algo}/seed-{r.seed} (training)")
        g = r.meta.get("git")
        if g:
            seen.setdefault(json.dumps({"git": g}, sort_keys=True), []).append(f"{r.algo}/seed-{r.seed}")
    for e in study.evals:
        v = e.meta.get("versions")
        if v:
            seen.setdefault(json.dumps(v, sort_keys=True), []).append(f"{e.algo}/seed-{e.seed} (evaluation)")
    seen.setdefault(json.dumps(current_versions(), sort_keys=True), []).append("this report")
    for k, who in seen.items():
        shown = who if len(who) <= 6 else who[:6] + [f"... {len(who) - 6} more"]
        parts.append(f"<details><summary>{html.escape(', '.join(shown))}</summary>"
                     f"{_pre(json.dumps(json.loads(k), indent=1))}</details>")
    wall = time.perf_counter() - t0
    parts.append(f"<p class='note'>Report built in {wall:.1f} s.</p>")
    page = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>exotherm report</title>"
            f"<style>{CSS}</style></head><body>" + "\n".join(parts) + "</body></html>\n")
    path = out / REPORT_FILE
    atomic_write_bytes(path, page.encode("utf-8"))
    bar.update(1)
    bar.close()
    figure_paths = [p for ps in fig_files.values() for p in ps]
    return ReportResult(html=path, tables=table_files, figures=figure_paths, wall_s=time.perf_counter() - t0)
