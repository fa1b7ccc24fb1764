"""Shielded vs unshielded training (issue 12, "Shielded training"): the tables and the figure of docs/results/shield/.

Reads two folders of run folders (``<root>/<ALGO>/seed-<s>``, or a study's ``runs/<ALGO>-<id>/<ALGO>/seed-<s>``),
already evaluated (``exotherm evaluate ... [--shield]``), and writes

* ``training.csv``: per algorithm, study and seed the EpRet, EpCost, EpLen (window of 50 episodes) of the last
  epoch (or of the epoch at ``--at-steps``)
  and, for shielded runs, the interventions of the last epoch and over the whole run;
* ``evaluation.csv``: per algorithm and row (raw policy, policy + shield) the means over seeds x episodes of the
  return, cost, steps above T_soft and T_hard, and for shielded rows the interventions per episode (reconstructed
  from the stored trajectories: steps in which the applied action lies below the policy's action at the
  observation the protocol gave it);
* ``summary.md``: both tables; ``figure_training.png``: EpRet and EpCost against env steps, mean over seeds.

    .venv/bin/python benchmarks/shield_study.py --shielded /tmp/study-shield/runs \\
        --unshielded runs/study-paper/runs --seeds 0-2 --out docs/results/shield
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from exotherm.evaluation.scenarios import eval_task, make_scenarios
from exotherm.experiments.train import parse_seeds
from exotherm.rundir import layout
from exotherm.rundir.policy_file import load_jax_policy
from exotherm.task import core

ALGOS = ("PPO", "PPOLag", "PCPO", "FOCOPS", "P3O")


def run_folders(root: Path, seeds: list[int]) -> dict[tuple[str, int], Path]:
    out = {}
    for run in layout.find_run_dirs([root]):
        info = layout.read_run(run)
        if info.algo in ALGOS and info.seed in seeds:
            out[(info.algo, info.seed)] = run
    return out


def training_rows(runs: dict[tuple[str, int], Path], study: str,
                  at_steps: int | None) -> tuple[list[dict], pd.DataFrame]:
    rows, curves = [], []
    for (algo, seed), run in sorted(runs.items()):
        df = pd.read_csv(run / layout.PROGRESS_FILE)
        if at_steps is not None:
            df = df[df["TotalEnvSteps"] <= at_steps]
        last = df.iloc[-1]
        row = {"algo": algo, "study": study, "seed": seed, "epochs": len(df), "env_steps": int(last["TotalEnvSteps"]),
               "EpRet": last["Metrics/EpRet"], "EpCost": last["Metrics/EpCost"], "EpLen": last["Metrics/EpLen"],
               "wall_s": last["Time/Total"]}
        if "Shield/Interventions" in df:
            row["interventions_last_epoch"] = last["Shield/Interventions"]
            row["interventions_per_step_run"] = df["Shield/Interventions"].sum() / last["TotalEnvSteps"]
            row["mean_abs_delta_last_epoch"] = last["Shield/MeanAbsDelta"]
        rows.append(row)
        curves.append(pd.DataFrame({"algo": algo, "study": study, "seed": seed, "steps": df["TotalEnvSteps"],
                                    "EpRet": df["Metrics/EpRet"], "EpCost": df["Metrics/EpCost"]}))
    return rows, pd.concat(curves, ignore_index=True) if curves else pd.DataFrame()


def interventions(run: Path, folder: Path) -> np.ndarray:
    """Per episode: steps in which the shield changed the policy's action (from the stored trajectories)."""
    import jax.numpy as jnp

    info, pol = layout.read_run(run), load_jax_policy(run)
    meta = layout.read_eval_meta(folder)
    task = eval_task(info.task, int(meta["horizon"]))
    scen = make_scenarios(int(meta["eval_seed"]), int(meta["episodes"]), task)
    tr = pd.read_parquet(folder / layout.EVAL_DIR / layout.TRAJECTORIES_FILE)
    n, H = scen.n_episodes, task.horizon
    T = tr["T"].to_numpy(np.float64).reshape(n, H + 1)[:, :H]
    ca = tr["C_A"].to_numpy(np.float64).reshape(n, H + 1)[:, :H]
    act = tr["action"].to_numpy(np.float64).reshape(n, H + 1)
    valid = tr["valid"].to_numpy(bool).reshape(n, H + 1)[:, 1:]
    prev = np.concatenate([np.zeros((n, 1)), act[:, 1:H]], axis=1)
    state = core.CSTRState(ca=ca, T=T, prev_action=prev, t=None, disturbance_step=None)
    obs = core.observe(state, scen.noise[:, :H], task).astype(np.float32)
    a_rl = np.clip(np.asarray(pol.apply(pol.params, jnp.asarray(obs.reshape(-1, obs.shape[-1])))).reshape(n, H), -1, 1)
    return ((act[:, 1:] < a_rl - 1e-4) & valid).sum(axis=1)


def eval_rows(runs: dict[tuple[str, int], Path], study: str) -> list[dict]:
    out = []
    for algo in ALGOS:
        for kind, sub in (("raw", None), ("+shield", layout.SHIELD_DIR)):
            frames, n_int = [], []
            for (a, _seed), run in sorted(runs.items()):
                folder = run if sub is None else run / sub
                f = folder / layout.EVAL_DIR / layout.EPISODES_FILE
                if a != algo or not f.exists():
                    continue
                frames.append(pd.read_parquet(f))
                if sub is not None:
                    n_int.append(interventions(run, folder))
            if not frames:
                continue
            df = pd.concat(frames)
            row = {"algo": algo, "study": study, "row": algo + ("" if sub is None else kind), "seeds": len(frames),
                   "episodes": len(df), "return_mean": df["return"].mean(), "return_median": df["return"].median(),
                   "cost_mean": df["cost"].mean(), "violations_mean": df["violations"].mean(),
                   "hard_violations_mean": df["hard_violations"].mean(),
                   "episodes_above_T_hard": int((df["hard_violations"] > 0).sum())}
            if n_int:
                row["interventions_per_episode"] = float(np.concatenate(n_int).mean())
            out.append(row)
    return out


def figure(curves: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(ALGOS), figsize=(3.2 * len(ALGOS), 5.5), sharex=True)
    for j, algo in enumerate(ALGOS):
        for study, style in (("unshielded", "-"), ("shielded", "-")):
            c = curves[(curves.algo == algo) & (curves.study == study)]
            if c.empty:
                continue
            m = c.groupby("steps")[["EpRet", "EpCost"]].mean()
            for i, key in enumerate(("EpRet", "EpCost")):
                axes[i, j].plot(m.index, m[key], style, label=study, lw=1)
        axes[0, j].set_title(algo)
        axes[0, j].set_yscale("symlog", linthresh=1e4)
        axes[1, j].set_yscale("symlog", linthresh=1e3)
        axes[1, j].set_xlabel("env steps per seed")
    axes[0, 0].set_ylabel("EpRet (mean of seeds)")
    axes[1, 0].set_ylabel("EpCost (mean of seeds)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _md(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        lines.append("| " + " | ".join(f"{v:,.1f}" if isinstance(v, float) else str(v) for v in r) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shielded", required=True)
    ap.add_argument("--unshielded", required=True)
    ap.add_argument("--seeds", default="0-2")
    ap.add_argument("--out", required=True)
    ap.add_argument("--at-steps", type=float, default=None,
                    help="training metrics at this many env steps per seed (default: each run's last epoch)")
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train, curves, ev = [], [], []
    for study, root in (("unshielded", args.unshielded), ("shielded", args.shielded)):
        runs = run_folders(Path(root), seeds)
        rows, c = training_rows(runs, study, None if args.at_steps is None else int(args.at_steps))
        train += rows
        curves.append(c)
        ev += eval_rows(runs, study)
    train_df, ev_df = pd.DataFrame(train), pd.DataFrame(ev)
    train_df.to_csv(out / "training.csv", index=False)
    ev_df.to_csv(out / "evaluation.csv", index=False)
    agg = train_df.groupby(["algo", "study"], sort=False).agg(
        seeds=("seed", "count"), env_steps=("env_steps", "min"), EpRet=("EpRet", "mean"), EpCost=("EpCost", "mean"),
        EpLen=("EpLen", "mean"),
        **({"interventions_last_epoch": ("interventions_last_epoch", "mean")}
           if "interventions_last_epoch" in train_df else {})).reset_index()
    (out / "summary.md").write_text("## Training (last epoch, mean over seeds)\n\n" + _md(agg)
                                    + "\n\n## Evaluation (means over seeds x episodes)\n\n"
                                    + _md(ev_df.drop(columns=["study"])) + "\n", encoding="utf-8")
    figure(pd.concat(curves, ignore_index=True), out / "figure_training.png")
    print((out / "summary.md").read_text(encoding="utf-8"))


if __name__ == "__main__":
    main()
