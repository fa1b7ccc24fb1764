"""``exotherm report``: tables, figures and one self-contained HTML page of a study."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="tables, figures and one self-contained HTML page of a study")
    p.add_argument("runs_dir", metavar="RUNS_DIR", help="folder holding the run folders and their evaluations")
    p.add_argument("-o", "--out", required=True, metavar="REPORT_DIR", help="output folder")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replications for the CIs (default: %(default)s)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exotherm.reports.report import build_report

    if args.reps < 1:
        raise ValueError(f"--reps must be a positive integer, got {args.reps}")
    print(build_report(args.runs_dir, args.out, reps=args.reps).summary())
    return 0
