"""``exotherm claims``: the paper's claims tested on one study, or several side by side."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("claims", help="test the paper's claims on one study, or several side by side")
    p.add_argument("runs_dirs", nargs="+", metavar="RUNS_DIR",
                   help="folder of run folders with their evaluations (one study each), or a committed "
                        "table_claims.csv of a study whose runs are gone (compared side by side only); "
                        "NAME=RUNS_DIR names it")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level (default: %(default)s)")
    p.add_argument("-o", "--out", default=None, metavar="DIR",
                   help="also write the tables (md, csv, tex) and a figure of the claims' metrics there")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exotherm.reports.claims import claims_table_from_csv, claims_tables, table_claims_side_by_side
    from exotherm.reports.study import load_study

    if not 0.0 < args.alpha < 1.0:
        raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")
    studies, committed, order = {}, {}, []
    for item in args.runs_dirs:
        name, sep, path = item.partition("=")
        name, path = (name, path) if sep else (Path(item).name or item, item)
        order.append(name)
        if name in studies or name in committed:
            raise ValueError(f"two studies are named {name!r}; name them NAME=RUNS_DIR")
        if Path(path).is_file() and path.endswith(".csv"):
            committed[name] = claims_table_from_csv(path)
        elif Path(path).is_dir():
            studies[name] = load_study(path)
        else:
            raise ValueError(f"{path}: not a folder of runs or a table_claims.csv")
    if not studies and len(committed) < 2:
        raise ValueError("give a folder of runs, or at least two committed claims tables to compare")
    several = len(order) > 1
    per, pairs = {}, []
    for name, study in studies.items():
        both = claims_tables(study, alpha=args.alpha)
        if both is None:
            raise ValueError(f"{name}: no claim of the paper can be tested there (its five algorithms need training "
                             "runs and evaluations, one variant of each)")
        t, p = both
        per[name] = dataclasses.replace(t, name=f"table_claims_{name}") if several else t
        pairs.append(dataclasses.replace(p, name=f"table_claim_pairs_{name}") if several else p)
    per |= {name: dataclasses.replace(t, name=f"table_claims_{name}") for name, t in committed.items()}
    per = {name: per[name] for name in order}
    out = [t for name, t in per.items() if name not in committed]
    if several:
        out.append(table_claims_side_by_side(per))
    for t in out:
        print(t.to_markdown())
    for t in out + pairs:  # the pairs go to files only: every p-value a text may quote
        if args.out:
            t.write(args.out)
    if args.out and studies:  # the figure needs each seed's numbers: run folders only
        from exotherm.reports.figures import figure_compare, save_figure

        fig = figure_compare(studies)
        for path in save_figure(fig, args.out, "figure_claims_compare"):
            print(f"wrote {path}")
        import matplotlib.pyplot as plt  # after figure_compare chose the Agg backend

        plt.close(fig)
    return 0
