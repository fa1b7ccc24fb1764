"""The predictive filter and the shield on the window-aware set against the time-blind one (issue 19).

    .venv/bin/python benchmarks/windowed_filter.py --safe-set windowed --rows PI+filter,NMPC+filter,PI+shield \
        [--episodes 100] [--eval-seed 1234] [--workers 2] --out DIR

On the protocol's scenarios (eval mode, 300 steps) each row's controller runs through the protocol's
rollout (:func:`exotherm.evaluation.protocol.rollout`) with the DP's set of ``--safe-set``
(``make_safety_filter(..., safe_set=...)``; the shield: ``safety.shield.build_shield(..., safe_set=...)``
with the defaults of ``shield_cfgs``, margin 1 K and the 3-sigma measurement box), and the per-episode
avoidable steps above T_hard come from the DP's per-scenario verdict
(:func:`exotherm.evaluation.avoidable.scenario_margins`, the columns ``evaluate --filter`` writes).
Rows:

* ``PI+filter``, ``NMPC+filter``: the PI baseline / the NMPC behind the predictive filter;
* ``PI+shield``: the PI baseline behind the shield as a deployment-time filter, a = min(a_PI, a_max)
  (clip to [-1, a_max]); its time per step is that of the jitted shield call from Python.

Writes ``<out>/episodes-<safe_set>.csv`` (one line per row and episode) and ``<out>/rows-<safe_set>.csv``
(one line per row: mean / median reward, cost, steps above T_soft and T_hard, avoidable steps above T_hard
and their episodes, interventions and solver failures per episode, rollout wall and CPU time per step);
``--table DIR`` writes ``DIR/table.md`` from them.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np
import pandas as pd

from exotherm.evaluation import catalogue as cat
from exotherm.evaluation.avoidable import avoidable_columns, scenario_margins
from exotherm.evaluation.controllers import ShieldedPython
from exotherm.evaluation.protocol import info_metrics, rollout
from exotherm.evaluation.scenarios import eval_task, make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.safety import SAFE_SETS
from exotherm.task.config import TaskConfig

ROWS = ("PI+filter", "NMPC+filter", "PI+shield")


def controller(row: str, model: CSTRParams, task: TaskConfig, safe_set: str):
    """The row's controller from the catalogue (the shield: PI on the Python path, its time per call timed)."""
    specs = {"PI+filter": cat.Filtered(inner=cat.PI(), safe_set=safe_set),
             "NMPC+filter": cat.Filtered(inner=cat.NMPC(), safe_set=safe_set),
             "PI+shield": cat.Shielded(inner=cat.PI(), safe_set=safe_set)}
    if row not in specs:
        raise ValueError(f"row must be one of {ROWS}, got {row!r}")
    return specs[row].build_python(model, task)


def cpu_s() -> float:
    """CPU seconds of this process and its finished children (the rollout's forked workers)."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


#: Mean reward of the DP's reward-optimal policy on the protocol's 100 scenarios (eval seed 1234):
#: docs/results/optimum-gap/table_frontier.csv, row DP-reward; the gap column of :func:`table` is against it.
DP_REWARD_100 = -39327.8


def table(folder: Path) -> str:
    """The markdown table of ``folder``'s rows-*.csv; the shield's time per step is its call's median."""
    rows = pd.concat([pd.read_csv(p) for p in sorted(folder.glob("rows-*.csv"))], ignore_index=True)
    lines = ["| controller | safe set | reward mean | reward median | gap to the DP [%] | steps > T_hard / episode "
             "| avoidable steps > T_hard (episodes) | interventions / episode | solver failures / episode "
             "| ms / step: filter CPU or shield call | rollout wall ms / step |", "|" + " --- |" * 11]
    for _, r in rows.sort_values(["row", "safe_set"], ascending=[True, False]).iterrows():
        gap = 100 * (DP_REWARD_100 - r.reward_mean) / abs(DP_REWARD_100)
        cpu = r.shield_call_median_us / 1e3 if "shield_call_median_us" in r and pd.notna(r.shield_call_median_us) \
            else r.cpu_ms_per_step
        lines.append(f"| {r.row} | {r.safe_set} | {r.reward_mean:,.1f} | {r.reward_median:,.1f} | {gap:.1f} "
                     f"| {r.steps_above_T_hard:.2f} | {r.avoidable_steps_above_T_hard} ({r.avoidable_episodes}) "
                     f"| {r.interventions_per_episode:.2f} | {r.solver_failures_per_episode:.2f} | {cpu:.2f} "
                     f"| {r.wall_ms_per_step:.2f} |")
    return "\n".join(lines).replace(",", " ") + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", metavar="DIR", help="only write DIR/table.md from DIR/rows-*.csv")
    ap.add_argument("--safe-set", choices=SAFE_SETS)
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--eval-seed", type=int, default=1234)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out")
    args = ap.parse_args()
    if args.table:
        text = table(Path(args.table))
        (Path(args.table) / "table.md").write_text(text)
        print(text)
        return
    if args.safe_set is None or args.out is None:
        ap.error("--safe-set and --out are required")
    model = CSTRParams()
    task = eval_task(TaskConfig(), 300)
    scen = make_scenarios(args.eval_seed, args.episodes, task)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    margins = scenario_margins(scen, model, task)
    episodes, summary = [], []
    for row in args.rows.split(","):
        t0 = time.perf_counter()
        ctrl = controller(row, model, task, args.safe_set)
        t_build = time.perf_counter() - t0
        t1, c1 = time.perf_counter(), cpu_s()
        workers = 1 if isinstance(ctrl, ShieldedPython) else args.workers  # jitted JAX does not fork well
        r = rollout(ctrl, scen, model, task, workers=workers)
        wall, cpu = time.perf_counter() - t1, cpu_s() - c1
        v = r["valid"]
        ep = pd.DataFrame({"row": row, "safe_set": args.safe_set, "episode": np.arange(args.episodes),
                           "reward": np.where(v, r["reward"], 0.0).sum(-1), "cost": np.where(v, r["cost"], 0.0).sum(-1),
                           "violations": np.where(v, r["T"] > task.soft_limit, False).sum(-1),
                           "hard_violations": np.where(v, r["T"] > task.hard_limit, False).sum(-1),
                           "max_T": np.where(v, r["T"], -np.inf).max(-1), **info_metrics(r)})
        ep = ep.assign(**avoidable_columns(ep["hard_violations"].to_numpy(), margins))
        steps = int(v.sum())
        s = {"row": row, "safe_set": args.safe_set, "episodes": args.episodes,
             "reward_mean": ep.reward.mean(), "reward_median": ep.reward.median(), "cost_mean": ep.cost.mean(),
             "steps_above_T_soft": ep.violations.mean(), "steps_above_T_hard": ep.hard_violations.mean(),
             "avoidable_steps_above_T_hard": int(ep.avoidable_hard_violations.sum()),
             "avoidable_episodes": int((ep.avoidable_hard_violations > 0).sum()),
             "saveable_episodes": int(ep.saveable.sum()),
             "interventions_per_episode": ep.interventions.mean() if "interventions" in ep else np.nan,
             "solver_failures_per_episode": ep.solver_failures.mean() if "solver_failures" in ep else np.nan,
             "build_s": t_build, "rollout_wall_s": wall, "rollout_cpu_s": cpu, "workers": workers,
             "wall_ms_per_step": 1e3 * wall / steps, "cpu_ms_per_step": 1e3 * cpu / steps,
             "load_after": os.getloadavg()[0]}
        if isinstance(ctrl, ShieldedPython):
            ts = np.asarray(ctrl.times[args.episodes:])  # the first episode's calls include the jit compile
            s.update(shield_call_median_us=1e6 * np.median(ts), shield_call_p99_us=1e6 * np.quantile(ts, 0.99))
        print(s, flush=True)
        episodes.append(ep)
        summary.append(s)
        pd.concat(episodes).to_csv(out / f"episodes-{args.safe_set}.csv", index=False)
        pd.DataFrame(summary).to_csv(out / f"rows-{args.safe_set}.csv", index=False)


if __name__ == "__main__":
    main()
