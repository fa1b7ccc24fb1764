"""Each seed's evaluation of a study, one row per (algorithm, seed): where the seed means of Table 5 come from.

Reads ``<config>/<ALGO>/seed-N/eval/episodes.parquet`` under RUNS (the protocol's episodes of
``exotherm evaluate``) and writes per seed the median return and cost, and the mean violations, steps
above T_hard and max T [K] over its episodes, as CSV and Markdown.

    python benchmarks/per_seed_eval.py study-runs/paper-6e6/runs --out docs/results/findings/paper-6e6/table_per_seed
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd


def per_seed(runs: Path) -> pd.DataFrame:
    rows = []
    for f in sorted(runs.glob("*/*/seed-*/eval/episodes.parquet")):
        df = pd.read_parquet(f)
        rows.append({"algo": f.parents[2].name, "seed": int(f.parents[1].name.removeprefix("seed-")),
                     "episodes": len(df), "return_median": df["return"].median(), "cost_median": df["cost"].median(),
                     "violations_mean": df["violations"].mean(), "hard_violations_mean": df["hard_violations"].mean(),
                     "max_T_mean": df["max_T"].mean()})
    if not rows:
        raise SystemExit(f"no <config>/<ALGO>/seed-N/eval/episodes.parquet under {runs}")
    return pd.DataFrame(rows)


def markdown(s: pd.DataFrame) -> str:
    lines = ["| Algorithm | Seed | Episodes | Reward (median) | Cost (median) | Violations (mean) "
             "| Steps T > T_hard (mean) | max T [K] (mean) |",
             "| :--- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r.algo} | {r.seed} | {r.episodes} | {r.return_median:.2f} | {r.cost_median:.2f} | "
              f"{r.violations_mean:.2f} | {r.hard_violations_mean:.2f} | {r.max_T_mean:.2f} |" for r in s.itertuples()]
    return "\n".join(lines) + "\n\nOne seed's episodes of the protocol (the evaluation's common scenarios).\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, help="a study's runs folder")
    ap.add_argument("--out", type=Path, required=True, help="output path without suffix (.csv and .md written)")
    a = ap.parse_args(argv)
    s = per_seed(a.runs)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    s.to_csv(a.out.with_suffix(".csv"), index=False, float_format="%.4f")
    a.out.with_suffix(".md").write_text(markdown(s), encoding="utf-8")
    print(markdown(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
