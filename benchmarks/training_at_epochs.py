"""Final-style training metrics of a study at chosen epochs: does a longer budget change them?

Reads every run's progress.csv under RUNS (``<config>/<ALGO>/seed-N/progress.csv``) and writes, per
algorithm and epoch, the mean and sample std over seeds of OmniSafe's window means EpRet, EpCost and
EpLen (the values Table 4 takes from the last epoch), as CSV and Markdown.

    python benchmarks/training_at_epochs.py study-runs/paper-6e6/runs --epochs 400,1200 \
        --out docs/results/findings/paper-6e6/table_budget
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

METRICS = {"Metrics/EpRet": "EpRet", "Metrics/EpCost": "EpCost", "Metrics/EpLen": "EpLen"}
STEPS = "TotalEnvSteps"


def per_seed(runs: Path, epochs: list[int]) -> pd.DataFrame:
    """One row per (algorithm, seed, epoch): the metrics at that epoch (1-based) of progress.csv."""
    rows = []
    for csv in sorted(runs.glob("*/*/seed-*/progress.csv")):
        df = pd.read_csv(csv)
        algo, seed = csv.parent.parent.name, int(csv.parent.name.removeprefix("seed-"))
        for e in epochs:
            if e > len(df):
                raise SystemExit(f"{csv}: {len(df)} epochs, fewer than {e}")
            r = df.iloc[e - 1]
            rows.append({"algo": algo, "seed": seed, "epoch": e, "env_steps": int(r[STEPS]),
                         **{v: float(r[k]) for k, v in METRICS.items()}})
    if not rows:
        raise SystemExit(f"no <config>/<ALGO>/seed-N/progress.csv under {runs}")
    return pd.DataFrame(rows)


def summary(seeds: pd.DataFrame) -> pd.DataFrame:
    """Mean and sample std (ddof=1) over seeds per (algorithm, epoch), in the order met."""
    g = seeds.groupby(["algo", "epoch"], sort=False)
    out = g[list(METRICS.values())].agg(["mean", "std"])
    out.columns = [f"{m}_{s}" for m, s in out.columns]
    out.insert(0, "seeds", g.size())
    out.insert(1, "env_steps", g["env_steps"].first())
    return out.reset_index()


def markdown(s: pd.DataFrame) -> str:
    lines = ["| Algorithm | Epoch | Env steps | Seeds | EpRet (mean ± std) | EpCost | EpLen |",
             "| :--- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in s.itertuples():
        lines.append(f"| {r.algo} | {r.epoch} | {r.env_steps:,} | {r.seeds} | {r.EpRet_mean:.1f} ± {r.EpRet_std:.1f} "
                     f"| {r.EpCost_mean:.1f} ± {r.EpCost_std:.1f} | {r.EpLen_mean:.1f} ± {r.EpLen_std:.1f} |")
    return "\n".join(lines) + ("\n\nOmniSafe's window means at the epoch's end (Table 4 takes the last epoch's); "
                               "std: sample std over seeds.\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, help="a study's runs folder")
    ap.add_argument("--epochs", default="400,1200", help="comma-separated epochs (1-based)")
    ap.add_argument("--out", type=Path, required=True, help="output path without suffix (.csv and .md written)")
    a = ap.parse_args(argv)
    try:
        epochs = [int(x) for x in a.epochs.split(",")]
    except ValueError:
        ap.error(f"--epochs must be integers separated by commas, got {a.epochs!r}")
    if any(e < 1 for e in epochs):
        ap.error("--epochs must be >= 1")
    s = summary(per_seed(a.runs, epochs))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    s.to_csv(a.out.with_suffix(".csv"), index=False, float_format="%.4f")
    a.out.with_suffix(".md").write_text(markdown(s), encoding="utf-8")
    print(markdown(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
