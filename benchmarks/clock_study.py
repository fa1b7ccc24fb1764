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
        --study no-clock=/tmp/clock/ref-runs --reference DP-reward=/tmp/clock/dp/DP-reward \\
        --compare clock,no-clock --out docs/results/clock

``profile.csv`` / ``.md``: where each study's raw policies (pooled over seeds) and each reference hold T
around the jump (at its step, before it; the mean T and action over the 20 steps before; the median peak after;
the mean T of the last 100 steps): pre-cooling shows as T below the setpoint (360 K) before the jump.

``compare.csv`` / ``.md`` (with ``--compare A,B``): per-seed mean returns of A against B, one-sided exact
Mann-Whitney U (A better).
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
        if not layout.is_finished(run):  # still training
            continue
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


def _profile(eval_dirs: list[Path]) -> dict:
    """Where the controller holds T around the jump, pooled over the folders' episodes: the state at the
    jump's step (before it), the mean T over the 20 steps before it, the peak after it, the last 100 steps."""
    pre, pre20, peak, late, act_pre = [], [], [], [], []
    for d in eval_dirs:
        ep = pd.read_parquet(d / layout.EPISODES_FILE).set_index("episode")
        tr = pd.read_parquet(d / layout.TRAJECTORIES_FILE)
        for e, g in tr.groupby("episode"):
            T, a, k = g["T"].to_numpy(), g["action"].to_numpy(), int(ep.loc[e, "disturbance_step"])
            pre.append(T[k])
            pre20.append(T[k - 20:k].mean())
            act_pre.append(np.nanmean(a[k - 20:k + 1]))
            peak.append(T[k:].max())
            late.append(T[-100:].mean())
    return {"T_at_jump_step": np.mean(pre), "T_mean_20_before": np.mean(pre20), "action_mean_20_before":
            np.mean(act_pre), "peak_T_after_jump_median": np.median(peak), "T_mean_last_100": np.mean(late)}


def profile_rows(study: str, root: Path) -> list[dict]:
    dirs = [run / layout.EVAL_DIR for _, _, run in _runs(root) if (run / layout.EVAL_DIR).exists()]
    return [{"study": study, **_profile(dirs)}] if dirs else []


def reference_rows(name: str, folder: Path) -> list[dict]:
    """A controller evaluated beside the runs (``<out>/DP-reward``, ``PI-baseline``): its 100 episodes."""
    f = next(iter(sorted(Path(folder).glob(f"**/{layout.EPISODES_FILE}"))))
    return [{"study": "reference", "row": name, "seed": "-", **_metrics(pd.read_parquet(f))}]


def compare_rows(evaluation: pd.DataFrame, pairs: list[tuple[str, str]]) -> list[dict]:
    """Per-seed mean returns of study A against study B (raw policy rows): one-sided exact Mann-Whitney U
    (A better), the pooled means and the difference."""
    from scipy.stats import mannwhitneyu

    raw = evaluation[(evaluation["seed"] != "all") & ~evaluation["row"].str.endswith("+shield")]
    out = []
    for a, b in pairs:
        ra = raw[raw["study"] == a]["return_mean"].to_numpy()
        rb = raw[raw["study"] == b]["return_mean"].to_numpy()
        p = mannwhitneyu(ra, rb, alternative="greater", method="exact").pvalue
        out.append({"A": a, "B": b, "seeds_A": len(ra), "seeds_B": len(rb), "mean_return_A": ra.mean(),
                    "mean_return_B": rb.mean(), "A_minus_B": ra.mean() - rb.mean(), "p_A_better": p})
    return out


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
    ap.add_argument("--reference", action="append", default=[],
                    help="NAME=FOLDER: a controller's evaluation folder (with episodes.parquet), e.g. the DP's")
    ap.add_argument("--compare", action="append", default=[], help="A,B: study A's seeds against study B's")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    studies = [s.split("=", 1) for s in args.study]
    args.out.mkdir(parents=True, exist_ok=True)
    ev = pd.DataFrame([r for name, root in studies for r in evaluation_rows(name, Path(root))]
                      + [r for ref in args.reference for r in reference_rows(*ref.split("=", 1))])
    _write(ev, args.out, "evaluation")
    prof = [r for name, root in studies for r in profile_rows(name, Path(root))]
    prof += [{"study": ref.split("=", 1)[0], **_profile([next(iter(sorted(Path(ref.split("=", 1)[1]).glob(
        f"**/{layout.EPISODES_FILE}")))).parent])} for ref in args.reference]
    _write(pd.DataFrame(prof), args.out, "profile", floatfmt=".2f")
    if args.compare:
        _write(pd.DataFrame(compare_rows(ev, [tuple(c.split(",", 1)) for c in args.compare])), args.out, "compare",
               floatfmt=".3g")
    _write(pd.DataFrame([r for name, root in studies for r in training_rows(name, Path(root))]), args.out, "training")
    clock = [r for name, root in studies for r in clock_rows(name, Path(root))]
    if clock:
        _write(pd.DataFrame(clock), args.out, "clock_response", floatfmt=".3f")
    print((args.out / "evaluation.md").read_text())
    if args.compare:
        print((args.out / "compare.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
