"""A Ray study's units and their training time: one row per unit (``<config>/units/<unit>.json``).

Per unit: its algorithm and seeds, the attempts it took (restarts resume from checkpoints), the
training wall summed over its attempts (progress.csv's ``Time/Total`` of its first seed at the last
epoch: the epochs kept, each timed once) and the last attempt's wall and CPU seconds (unit.json).

    python benchmarks/study_units.py study-runs/paper-6e6/runs --out docs/results/findings/paper-6e6/table_units
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd


def units(runs: Path) -> pd.DataFrame:
    rows = []
    for f in sorted(runs.glob("*/units/*.json")):
        u = json.loads(f.read_text(encoding="utf-8"))
        algo, seeds = u["algo"], u["seeds"]
        prog = pd.read_csv(f.parents[1] / algo / f"seed-{seeds[0]}" / "progress.csv")
        rows.append({"unit": u["unit"], "algo": algo, "seeds": len(seeds), "epochs": len(prog),
                     "attempts": u.get("attempts", 1), "train_wall_s": float(prog["Time/Total"].iloc[-1]),
                     "last_attempt_wall_s": u["train_wall_s"], "last_attempt_cpu_s": u["cpu_s"]})
    if not rows:
        raise SystemExit(f"no <config>/units/<unit>.json under {runs}")
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame) -> str:
    lines = ["| Unit | Algorithm | Seeds | Epochs | Attempts | Training wall, all attempts [s] "
             "| Last attempt: wall [s] | Last attempt: CPU [s] |",
             "| :--- | :--- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r.unit} | {r.algo} | {r.seeds} | {r.epochs} | {r.attempts} | {r.train_wall_s:.0f} | "
              f"{r.last_attempt_wall_s:.0f} | {r.last_attempt_cpu_s:.0f} |" for r in df.itertuples()]
    return "\n".join(lines) + ("\n\nSeeds of a unit are vmapped in one process; wall times under whatever load "
                               "the machine had.\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, help="a Ray study's runs folder")
    ap.add_argument("--out", type=Path, required=True, help="output path without suffix (.csv and .md written)")
    a = ap.parse_args(argv)
    df = units(a.runs)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(a.out.with_suffix(".csv"), index=False, float_format="%.1f")
    a.out.with_suffix(".md").write_text(markdown(df), encoding="utf-8")
    print(markdown(df))
    return 0


if __name__ == "__main__":
    sys.exit(main())
