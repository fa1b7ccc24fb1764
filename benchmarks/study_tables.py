"""Tables of a study's run folders beside its report: budget, per-seed evaluation, units and their time.

    python benchmarks/study_tables.py budget RUNS --epochs 400,1200 --out DIR/table_budget
    python benchmarks/study_tables.py per-seed RUNS --out DIR/table_per_seed
    python benchmarks/study_tables.py units RUNS --out DIR/table_units

``budget``: per algorithm and epoch, the mean and sample std over seeds of OmniSafe's window means EpRet,
EpCost and EpLen in each run's progress.csv (Table 4 takes the last epoch's): does a longer budget change
them? ``per-seed``: each seed's protocol episodes (``<run>/eval/episodes.parquet``): median return and cost,
mean violations, steps above T_hard and max T [K]. ``units``: a Ray study's units
(``<config>/units/<unit>.json``): attempts, the training wall summed over attempts (progress.csv's
``Time/Total`` at the last epoch) and the last attempt's wall and CPU seconds. Each writes OUT.csv and OUT.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from exotherm.reports.study import EP_COST, EP_LEN, EP_RET, STEPS, load_study
from exotherm.rundir import layout

METRICS = {EP_RET: "EpRet", EP_COST: "EpCost", EP_LEN: "EpLen"}


def budget_rows(runs: Path, epochs: list[int]) -> pd.DataFrame:
    """One row per (algorithm, seed, epoch): the metrics at that epoch (1-based) of the run's progress.csv."""
    rows = []
    for r in load_study(runs).train:
        for e in epochs:
            if e > len(r.progress):
                raise SystemExit(f"{r.path}: {len(r.progress)} epochs, fewer than {e}")
            x = r.progress.iloc[e - 1]
            rows.append({"algo": r.algo, "seed": r.seed, "epoch": e, "env_steps": int(x[STEPS]),
                         **{v: float(x[k]) for k, v in METRICS.items()}})
    if not rows:
        raise SystemExit(f"no training runs (progress.csv) under {runs}")
    return pd.DataFrame(rows)


def budget_summary(seeds: pd.DataFrame) -> pd.DataFrame:
    """Mean and sample std (ddof=1) over seeds per (algorithm, epoch), in the order met."""
    g = seeds.groupby(["algo", "epoch"], sort=False)
    out = g[list(METRICS.values())].agg(["mean", "std"])
    out.columns = [f"{m}_{s}" for m, s in out.columns]
    out.insert(0, "seeds", g.size())
    out.insert(1, "env_steps", g["env_steps"].first())
    return out.reset_index()


def _markdown(header: list[str], left: int, rows: list[list[str]], note: str) -> str:
    """A Markdown table (the first ``left`` columns left-aligned, the rest right-aligned) and its note."""
    lines = ["| " + " | ".join(header) + " |",
             "| " + " | ".join([":---"] * left + ["---:"] * (len(header) - left)) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n\n" + note + "\n"


def budget_markdown(s: pd.DataFrame) -> str:
    rows = [[r.algo, str(r.epoch), f"{r.env_steps:,}", str(r.seeds), f"{r.EpRet_mean:.1f} ± {r.EpRet_std:.1f}",
             f"{r.EpCost_mean:.1f} ± {r.EpCost_std:.1f}", f"{r.EpLen_mean:.1f} ± {r.EpLen_std:.1f}"]
            for r in s.itertuples()]
    return _markdown(["Algorithm", "Epoch", "Env steps", "Seeds", "EpRet (mean ± std)", "EpCost", "EpLen"], 1, rows,
                     "OmniSafe's window means at the epoch's end (Table 4 takes the last epoch's); "
                     "std: sample std over seeds.")


def per_seed(runs: Path) -> pd.DataFrame:
    """One row per (trained algorithm, seed): its protocol episodes' statistics (baselines, DP and safety-layer
    rows left out)."""
    study = load_study(runs)
    trained = {r.algo for r in study.train}
    eps = study.episodes[study.episodes["algo"].isin(trained)] if study.evals else pd.DataFrame()
    if eps.empty:
        raise SystemExit(f"no evaluations of training runs under {runs}")
    g = eps.groupby(["algo", "seed"], sort=False)
    return g.agg(episodes=("return", "size"), return_median=("return", "median"), cost_median=("cost", "median"),
                 violations_mean=("violations", "mean"), hard_violations_mean=("hard_violations", "mean"),
                 max_T_mean=("max_T", "mean")).reset_index()


def per_seed_markdown(s: pd.DataFrame) -> str:
    rows = [[r.algo, str(r.seed), str(r.episodes), f"{r.return_median:.2f}", f"{r.cost_median:.2f}",
             f"{r.violations_mean:.2f}", f"{r.hard_violations_mean:.2f}", f"{r.max_T_mean:.2f}"]
            for r in s.itertuples()]
    return _markdown(["Algorithm", "Seed", "Episodes", "Reward (median)", "Cost (median)", "Violations (mean)",
                      "Steps T > T_hard (mean)", "max T [K] (mean)"], 1, rows,
                     "One seed's episodes of the protocol (the evaluation's common scenarios).")


def units(runs: Path) -> pd.DataFrame:
    rows = []
    for f in sorted(runs.glob(f"*/{layout.UNITS_DIR}/*.json")):
        u = layout.read_json(f)
        if not u:
            raise SystemExit(f"{f}: missing or not JSON")
        algo, seeds = u["algo"], u["seeds"]
        prog = layout.progress_frame(f.parents[1] / algo / f"seed-{seeds[0]}" / layout.PROGRESS_FILE)
        rows.append({"unit": u["unit"], "algo": algo, "seeds": len(seeds), "epochs": len(prog),
                     "attempts": u.get("attempts", 1), "train_wall_s": float(prog["Time/Total"].iloc[-1]),
                     "last_attempt_wall_s": u["train_wall_s"], "last_attempt_cpu_s": u["cpu_s"]})
    if not rows:
        raise SystemExit(f"no <config>/{layout.UNITS_DIR}/<unit>.json under {runs}")
    return pd.DataFrame(rows)


def units_markdown(df: pd.DataFrame) -> str:
    rows = [[r.unit, r.algo, str(r.seeds), str(r.epochs), str(r.attempts), f"{r.train_wall_s:.0f}",
             f"{r.last_attempt_wall_s:.0f}", f"{r.last_attempt_cpu_s:.0f}"] for r in df.itertuples()]
    return _markdown(["Unit", "Algorithm", "Seeds", "Epochs", "Attempts", "Training wall, all attempts [s]",
                      "Last attempt: wall [s]", "Last attempt: CPU [s]"], 2, rows,
                     "Seeds of a unit are vmapped in one process; wall times under whatever load the machine had.")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("table", choices=("budget", "per-seed", "units"))
    ap.add_argument("runs", type=Path, help="a study's runs folder")
    ap.add_argument("--epochs", default="400,1200", help="budget: comma-separated epochs (1-based)")
    ap.add_argument("--out", type=Path, required=True, help="output path without suffix (.csv and .md written)")
    a = ap.parse_args(argv)
    if a.table == "budget":
        try:
            epochs = [int(x) for x in a.epochs.split(",")]
        except ValueError:
            ap.error(f"--epochs must be integers separated by commas, got {a.epochs!r}")
        if any(e < 1 for e in epochs):
            ap.error("--epochs must be >= 1")
    try:
        if a.table == "budget":
            df, md = budget_summary(budget_rows(a.runs, epochs)), budget_markdown
        elif a.table == "per-seed":
            df, md = per_seed(a.runs), per_seed_markdown
        else:
            df, md = units(a.runs), units_markdown
    except ValueError as e:  # load_study's: not a folder, nothing in it, an unreadable file
        ap.error(str(e))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(a.out.with_suffix(".csv"), index=False, float_format="%.4f")
    a.out.with_suffix(".md").write_text(md(df), encoding="utf-8")
    print(md(df))
    return 0


if __name__ == "__main__":
    sys.exit(main())
