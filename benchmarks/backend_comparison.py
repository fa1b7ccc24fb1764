"""Cross-validation of the JAX engine against OmniSafe 0.5.0: same config, budget and seeds.

    .venv/bin/python benchmarks/backend_comparison.py --algos PPOLag,PCPO --seeds 0-2 --total-steps 5e4 \
        --root runs/validation --out docs/results/validation [--train] [--evaluate 20]

* ``--train``: trains both backends first (``exotherm train`` and ``exotherm train --backend
  omnisafe``, into ``<root>/jax`` and ``<root>/omnisafe``); finished runs are skipped.
* Learning curves: Metrics/EpRet, EpCost, EpLen (and the Lagrange multiplier where there is one)
  against TotalEnvSteps, mean over seeds with the min-max band, both backends overlaid, one
  figure per algorithm (``<out>/curves-<algo>.png``).
* Two-sample tests per algorithm and metric, over seeds (one value per seed and backend):
  the final epoch's value (OmniSafe's window of the last 50 episodes) and the mean over all
  epochs; Welch's t-test (``scipy.stats.ttest_ind(equal_var=False)``) and Mann-Whitney U
  (two-sided, exact).  With 3 seeds per side these tests only catch large differences: a
  p-value above 0.05 is "no difference detected at this budget", not equivalence.
* ``--evaluate N``: ``exotherm evaluate`` on both (N episodes per seed, the same scenarios),
  then the same tests on each seed's mean evaluation return, cost and violation count.

Writes ``<out>/results.json`` and ``<out>/results.md`` (the table quoted in docs/validation.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

CURVE_METRICS = ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "Metrics/LagrangeMultiplier")
TEST_METRICS = ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen")
EVAL_METRICS = ("return", "cost", "violations")
BACKENDS = ("jax", "omnisafe")
COLORS = {"jax": "tab:blue", "omnisafe": "tab:orange"}


def read_runs(root: Path, algo: str, seeds: list[int]) -> list[dict[str, np.ndarray]]:
    from exotherm.rundir.layout import read_progress, run_path

    out = []
    for s in seeds:
        cols, rows = read_progress(run_path(root, algo, s) / "progress.csv")
        if not rows:
            raise SystemExit(f"no progress.csv rows in {run_path(root, algo, s)}")
        out.append({c: np.array([np.nan if r.get(c) is None else r[c] for r in rows], float) for c in cols})
    return out


def two_sample(a: list[float], b: list[float]) -> dict[str, float]:
    from scipy import stats

    a, b = np.asarray(a, float), np.asarray(b, float)
    res = {"jax_mean": float(np.mean(a)), "jax_std": float(np.std(a, ddof=1)) if len(a) > 1 else float("nan"),
           "omnisafe_mean": float(np.mean(b)),
           "omnisafe_std": float(np.std(b, ddof=1)) if len(b) > 1 else float("nan")}
    if np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and len(a) > 1 and len(b) > 1:
        res["welch_p"] = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
        res["mannwhitney_p"] = float(stats.mannwhitneyu(a, b, alternative="two-sided", method="exact").pvalue)
    else:
        res["welch_p"] = res["mannwhitney_p"] = float("nan")
    return res


def plot_algo(algo: str, runs: dict[str, list[dict[str, np.ndarray]]], cost_limit: float | None, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [m for m in CURVE_METRICS if all(m in r for rs in runs.values() for r in rs)]
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.4), squeeze=False)
    for ax, m in zip(axes[0], metrics, strict=True):
        for backend, rs in runs.items():
            n = min(len(r[m]) for r in rs)
            x = rs[0]["TotalEnvSteps"][:n]
            y = np.stack([r[m][:n] for r in rs])
            ax.plot(x, np.nanmean(y, axis=0), color=COLORS[backend], label=f"{backend} (n={len(rs)})")
            ax.fill_between(x, np.nanmin(y, axis=0), np.nanmax(y, axis=0), color=COLORS[backend], alpha=0.2)
        if m == "Metrics/EpCost" and cost_limit is not None:
            ax.axhline(cost_limit, color="k", ls="--", lw=0.8, label=f"cost limit {cost_limit:g}")
        ax.set_title(m.split("/", 1)[1])
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"{algo}: JAX engine vs OmniSafe 0.5.0 (mean over seeds, min-max band)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def evaluate_means(root: Path, algo: str, seeds: list[int], episodes: int) -> list[dict[str, float]]:
    import pandas as pd

    from exotherm.rundir.layout import run_path

    subprocess.run([sys.executable, "-m", "exotherm.cli", "evaluate", str(root / algo), "--episodes", str(episodes)],
                   check=True, stdout=subprocess.DEVNULL)
    out = []
    for s in seeds:
        df = pd.read_parquet(run_path(root, algo, s) / "eval" / "episodes.parquet")
        out.append({m: float(df[m].mean()) for m in EVAL_METRICS})
    return out


def train_both(algo: str, seeds: str, total_steps: str, root: Path, jobs: int) -> None:
    from exotherm.experiments.omnisafe_backend import train_omnisafe
    from exotherm.experiments.train import train

    train(algo, seeds=seeds, out=root / "jax", total_steps=total_steps, progress=False)
    train_omnisafe(algo, seeds=seeds, out=root / "omnisafe", total_steps=total_steps, progress=True, jobs=jobs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", default="PPO,PPOLag,PCPO,FOCOPS,P3O")
    ap.add_argument("--seeds", default="0-2")
    ap.add_argument("--total-steps", default="5e4")
    ap.add_argument("--root", default="runs/validation", help="<root>/jax and <root>/omnisafe hold the run folders")
    ap.add_argument("--out", default="docs/results/validation")
    ap.add_argument("--train", action="store_true", help="train both backends first (finished runs are skipped)")
    ap.add_argument("--jobs", type=int, default=2, help="OmniSafe seeds trained side by side")
    ap.add_argument("--evaluate", type=int, default=0, metavar="N", help="also evaluate, N episodes per seed")
    args = ap.parse_args()

    from exotherm.experiments.train import parse_seeds
    from exotherm.runconfig import load_config

    seeds = parse_seeds(args.seeds)
    root, out = Path(args.root), Path(args.out)
    results: dict[str, dict] = {}
    for algo in args.algos.split(","):
        if args.train:
            train_both(algo, args.seeds, args.total_steps, root, args.jobs)
        runs = {b: read_runs(root / b, algo, seeds) for b in BACKENDS}
        plot_algo(algo, runs, load_config(algo).cost_limit, out / f"curves-{algo}.png")
        res: dict[str, dict] = {"steps": int(min(r["TotalEnvSteps"][-1] for rs in runs.values() for r in rs))}
        for m in TEST_METRICS:
            res[f"final {m}"] = two_sample(*[[float(r[m][-1]) for r in runs[b]] for b in BACKENDS])
            res[f"mean {m}"] = two_sample(*[[float(np.nanmean(r[m])) for r in runs[b]] for b in BACKENDS])
        if args.evaluate:
            ev = {b: evaluate_means(root / b, algo, seeds, args.evaluate) for b in BACKENDS}
            for m in EVAL_METRICS:
                res[f"eval {m}"] = two_sample(*[[e[m] for e in ev[b]] for b in BACKENDS])
        results[algo] = res
        print(f"{algo}: done", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"seeds": seeds, "results": results}, indent=2) + "\n")
    lines = ["| algo | steps/seed | quantity | JAX mean ± sd | OmniSafe mean ± sd | Welch p | Mann-Whitney p |",
             "|---|---|---|---|---|---|---|"]
    for algo, res in results.items():
        for key, r in res.items():
            if key == "steps":
                continue
            lines.append(f"| {algo} | {res['steps']:,} | {key} | {r['jax_mean']:.4g} ± {r['jax_std']:.3g} | "
                         f"{r['omnisafe_mean']:.4g} ± {r['omnisafe_std']:.3g} | {r['welch_p']:.3f} | "
                         f"{r['mannwhitney_p']:.3f} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
