"""A learned controller's protocol evaluation against the DP's on the same scenarios, one row per seed.

    nice -n 5 .venv/bin/python benchmarks/learning_summary.py --dp runs/dagger/DP-reward \
        --runs runs/dagger/DAgger --out docs/results/learning/dagger.csv

Reads ``<run>/eval/episodes.parquet`` of every seed below ``--runs`` (and of its ``+filter`` twin beside it,
where ``exotherm evaluate --filter`` wrote one, and of its ``+shield`` twin ``<run>/shield/eval/``, where
``exotherm evaluate --shield`` wrote one) and the DP-reward row's; they must share the eval
seed, the episode count and the scenarios (checked on the initial states).  Per row: mean return and the
DP's, the reward lost against the DP in % of |E[R_DP]|, the episodes within 5% of the DP's return, the steps
above T_hard and, where the evaluation recorded them (``--filter``), the avoidable ones (in scenarios
the DP's sets can save; ``--avoidable`` computes them where the evaluation did not, with the DP pass
``exotherm evaluate --filter`` uses, for the first run's task), the episodes with any and the share of
the reward lost in those episodes, the training CPU time of the run (``Time/Total`` of progress.csv is
wall time; the CPU seconds are given with ``--cpu-s``).
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd


def _episodes(folder: Path) -> pd.DataFrame:
    return pd.read_parquet(folder / "eval" / "episodes.parquet").sort_values("episode").reset_index(drop=True)


def row(name: str, seed: int, ep: pd.DataFrame, dp: pd.DataFrame) -> dict:
    if len(ep) != len(dp) or not np.allclose(ep["C_A0"], dp["C_A0"]) or not np.allclose(ep["T0"], dp["T0"]):
        raise ValueError(f"{name} seed {seed}: not the DP's scenarios")
    r, r_dp = float(ep["return"].mean()), float(dp["return"].mean())
    out = {"controller": name, "seed": seed, "episodes": len(ep), "mean_return": round(r, 1),
           "dp_mean_return": round(r_dp, 1), "gap_pct": round(100.0 * (r_dp - r) / abs(r_dp), 1),
           "median_return": round(float(ep["return"].median()), 1), "mean_cost": round(float(ep["cost"].mean()), 1),
           "hard_steps": int(ep["hard_violations"].sum()), "dp_hard_steps": int(dp["hard_violations"].sum()),
           "episodes_above_T_hard": int((ep["hard_violations"] > 0).sum())}
    if "interventions" in ep and ep["interventions"].notna().all():  # behind the safety filter
        out["interventions_per_episode"] = round(float(ep["interventions"].mean()), 2)
        out["mean_abs_delta"] = round(float(ep["mean_abs_delta"].mean()), 3)
        out["solver_failures"] = int(ep["solver_failures"].sum())
    rel = (ep["return"] - dp["return"]) / dp["return"].abs()
    out["episodes_within_5pct_of_dp"] = int((rel > -0.05).sum())
    if "avoidable_hard_violations" in ep and ep["avoidable_hard_violations"].notna().all():
        bad = ep["avoidable_hard_violations"] > 0
        lost = dp["return"] - ep["return"]
        out["avoidable_hard_steps"] = int(ep["avoidable_hard_violations"].sum())
        out["episodes_avoidably_above_T_hard"] = int(bad.sum())
        # where the reward is lost: the share of the total loss against the DP in those episodes
        out["share_of_loss_in_them_pct"] = round(100.0 * float(lost[bad].sum() / lost.sum()), 1)
    return out


def _avoidable(run: Path, dp: pd.DataFrame) -> Callable[[pd.DataFrame], pd.DataFrame]:
    """``ep -> ep`` with the avoidable-violation columns added where missing (the scenarios of ``dp``'s
    evaluation, the task of ``run``; the DP pass of ``exotherm evaluate --filter``)."""
    from exotherm.experiments.evaluate import avoidable_fn
    from exotherm.oracle.grid import DEFAULT_RESOLUTION
    from exotherm.rundir.layout import read_eval_meta, read_run

    meta, info = read_eval_meta(run), read_run(run)
    if meta is None or meta["episodes"] != len(dp):
        raise ValueError(f"{run}: no evaluation of the DP's {len(dp)} episodes")
    cols = avoidable_fn(info.model, info.task, len(dp), int(meta["eval_seed"]), int(meta["horizon"]),
                        DEFAULT_RESOLUTION)

    def add(ep: pd.DataFrame) -> pd.DataFrame:
        if "avoidable_hard_violations" in ep and ep["avoidable_hard_violations"].notna().all():
            return ep
        return ep.assign(**cols(ep))

    return add


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dp", required=True, help="the DP-reward evaluation folder (exotherm evaluate --oracle)")
    p.add_argument("--runs", required=True, help="the algorithm's folder of seed-<s> run folders")
    p.add_argument("--cpu-s", type=float, default=None, help="the training job's CPU seconds (all seeds), if measured")
    p.add_argument("--avoidable", action="store_true",
                   help="compute the avoidable steps above T_hard where the evaluation did not record them")
    p.add_argument("--name", default=None, help="the rows' controller name (default: the --runs folder's name)")
    p.add_argument("--append", action="store_true", help="keep the rows already in --out (the columns joined)")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    dp = _episodes(Path(args.dp))
    runs = Path(args.runs)
    name = args.name or runs.name
    seeds = sorted(runs.glob("seed-*"))
    add = _avoidable(seeds[0], dp) if args.avoidable else (lambda ep: ep)
    rows = []
    for run in seeds:
        seed = int(run.name.removeprefix("seed-"))
        rows.append(row(name, seed, add(_episodes(run)), dp))
        done = json.loads((run / "done.json").read_text())
        rows[-1]["train_env_steps"] = done["total_env_steps"]
        rows[-1]["train_cpu_s_job"] = args.cpu_s if args.cpu_s is not None else ""
        filt = runs.parent / (runs.name + "+filter") / run.name
        if (filt / "eval" / "episodes.parquet").exists():
            meta = json.loads((filt / "eval" / "meta.json").read_text())
            rows.append({**row(runs.name + "+filter", seed, _episodes(filt), dp),
                         "train_env_steps": done["total_env_steps"], "train_cpu_s_job": rows[-1]["train_cpu_s_job"],
                         "filter_safe_set": meta.get("safe_set", ""),
                         "filter_rollout_wall_s": round(float(meta.get("rollout_wall_s", float("nan"))), 1)})
        shield = run / "shield"
        if (shield / "eval" / "episodes.parquet").exists():
            meta = json.loads((shield / "eval" / "meta.json").read_text())
            rows.append({**row(name + "+shield", seed, add(_episodes(shield)), dp),
                         "train_env_steps": done["total_env_steps"], "train_cpu_s_job": rows[-1]["train_cpu_s_job"],
                         "shield_safe_set": meta.get("shield_safe_set", "")})
    out = Path(args.out)
    if args.append and out.exists():
        with open(out, newline="") as fh:
            rows = list(csv.DictReader(fh)) + rows
    keys = list(dict.fromkeys(k for r in rows for k in r))
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print(r)


if __name__ == "__main__":
    main()
