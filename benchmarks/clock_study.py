"""A clock in the observation (``task.observe_time``): the tables of docs/results/clock/.

Reads folders of run folders (``<root>/<ALGO>/seed-<s>``), already evaluated (``exotherm evaluate ROOT
--shield``), one per study (``--study NAME=ROOT``, repeatable), and writes to ``--out``

* ``evaluation.csv`` / ``.md``: per study, row (policy, policy + shield) and seed, then pooled over the seeds
  (``all``: the 3 x 100 episodes): mean and median return, mean cost, steps above T_soft (``violations``) and
  T_hard (``hard_violations``) per episode, episodes with any step above T_hard, RMS T error;
* ``training.csv`` / ``.md``: the last epoch's EpRet, EpCost, EpLen (window of 50 episodes) and the training
  wall time (``Time/Total``) per run;
* ``clock_response.csv`` / ``.md``: for the runs that observe the clock, the policy's mean action at the
  setpoint (C_A = 0.35, T = 360, a_prev = the action there at t = 0) as the clock runs over the episode, and the
  observation normaliser's mean and std of the clock column (how much of the episode training saw).

    PYTHONPATH=src .venv/bin/python benchmarks/clock_study.py --study clock=/tmp/clock/runs \\
        --study no-clock=/tmp/clock/ref-runs --out docs/results/clock
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from exotherm.rundir import layout
from exotherm.rundir.policy_file import Policy, read_policy

HORIZON = 300
CLOCK_STEPS = (0, 20, 40, 50, 60, 70, 80, 100, 150, 200, 299)


def _runs(root: Path) -> list[tuple[str, int, Path]]:
    out = []
    for run in layout.find_run_dirs([root]):
        info = layout.read_run(run)
        out.append((info.algo, info.seed, run))
    return sorted(out)


def _metrics(df: pd.DataFrame) -> dict:
    return {"episodes": len(df), "return_mean": df["return"].mean(), "return_median": df["return"].median(),
            "cost_mean": df["cost"].mean(), "violations_mean": df["violations"].mean(),
            "hard_violations_mean": df["hard_violations"].mean(),
            "episodes_above_T_hard": int((df["hard_violations"] > 0).sum()), "rmse_T_mean": df["rmse_T"].mean()}


def evaluation_rows(study: str, root: Path) -> list[dict]:
    rows = []
    for suffix, sub in (("", layout.EVAL_DIR), ("+shield", Path(layout.SHIELD_DIR) / layout.EVAL_DIR)):
        frames, name = [], None
        for algo, seed, run in _runs(root):
            f = run / sub / layout.EPISODES_FILE
            if not f.exists():
                continue
            df = pd.read_parquet(f)
            frames.append(df)
            name = algo + suffix
            rows.append({"study": study, "row": name, "seed": str(seed), **_metrics(df)})
        if frames:
            rows.append({"study": study, "row": name, "seed": "all", **_metrics(pd.concat(frames))})
    return rows


def training_rows(study: str, root: Path) -> list[dict]:
    rows = []
    for algo, seed, run in _runs(root):
        df = pd.read_csv(run / layout.PROGRESS_FILE)
        last = df.iloc[-1]
        rows.append({"study": study, "algo": algo, "seed": seed, "env_steps": int(last["TotalEnvSteps"]),
                     "EpRet": last["Metrics/EpRet"], "EpCost": last["Metrics/EpCost"], "EpLen": last["Metrics/EpLen"],
                     "train_wall_s": last["Time/Total"]})
    return rows


def clock_rows(study: str, root: Path) -> list[dict]:
    rows = []
    for algo, seed, run in _runs(root):
        pol = Policy(read_policy(run / layout.POLICY_FILE), str(run))
        if pol.obs_dim != 4:
            continue
        a0 = float(pol.act(np.array([0.35, 360.0, 0.0, 0.0], np.float32))[0])
        for _ in range(20):  # a_prev at the fixed point of the policy at the setpoint, t = 0
            a0 = float(np.clip(pol.act(np.array([0.35, 360.0, a0, 0.0], np.float32))[0], -1, 1))
        row = {"study": study, "algo": algo, "seed": seed, "clock_obs_mean": float(pol.obs_mean[3]),
               "clock_obs_std": float(pol.obs_std[3])}
        for k in CLOCK_STEPS:
            row[f"a(t={k})"] = float(np.clip(pol.act(np.array([0.35, 360.0, a0, k / HORIZON], np.float32))[0], -1, 1))
        rows.append(row)
    return rows


def _markdown(df: pd.DataFrame, floatfmt: str) -> str:
    def cell(v) -> str:
        return format(v, floatfmt) if isinstance(v, (float, np.floating)) else str(v)

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def _write(df: pd.DataFrame, out: Path, stem: str, floatfmt: str = ".1f") -> None:
    df.to_csv(out / f"{stem}.csv", index=False)
    (out / f"{stem}.md").write_text(_markdown(df, floatfmt))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", action="append", required=True, help="NAME=ROOT (repeatable)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    studies = [s.split("=", 1) for s in args.study]
    args.out.mkdir(parents=True, exist_ok=True)
    _write(pd.DataFrame([r for name, root in studies for r in evaluation_rows(name, Path(root))]), args.out,
           "evaluation")
    _write(pd.DataFrame([r for name, root in studies for r in training_rows(name, Path(root))]), args.out, "training")
    clock = [r for name, root in studies for r in clock_rows(name, Path(root))]
    if clock:
        _write(pd.DataFrame(clock), args.out, "clock_response", floatfmt=".3f")
    print((args.out / "evaluation.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
