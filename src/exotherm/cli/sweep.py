"""``exotherm sweep``: the command-line front of :mod:`exotherm.experiments.sweep`.

    exotherm sweep SPEC.yaml [--address ADDR] [--out DIR] [--num-cpus N] [--dry-run]

Runs the grid of SPEC.yaml (algorithms x seeds x config overrides x env variants) as
Ray tasks: on a new local Ray instance by default (``--num-cpus`` of this machine's
cores), on a running cluster with ``--address`` (``auto``, ``HEAD:6379`` or
``ray://HEAD:10001``).  Rerun the same command after an interruption: finished units
are skipped, unfinished ones resume from their checkpoints.  See docs/scaling.md.

Only argparse is imported at parser-build time; Ray and JAX load when a sweep starts.
"""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="run a grid of training jobs + evaluations on Ray (resumable)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", metavar="SPEC.yaml", help="the sweep spec (see docs/scaling.md)")
    p.add_argument("--address", default=None,
                   help="address of a running Ray cluster (default: start a local Ray instance)")
    p.add_argument("--out", default="runs/sweep", help="output root of the run folders (default: runs/sweep)")
    p.add_argument("--num-cpus", type=int, default=None,
                   help="CPUs of the local Ray instance (default: all cores); not with --address")
    p.add_argument("--dry-run", action="store_true", help="validate the spec and list its units; run nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or status lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exotherm.experiments.sweep import describe, load_spec, plan_units, run_grid

    if args.num_cpus is not None and args.num_cpus < 1:
        raise ValueError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    if args.num_cpus is not None and args.address:
        raise ValueError("--num-cpus sizes a local Ray instance; it cannot be given with --address")
    spec = load_spec(args.spec)
    units = plan_units(spec)
    if args.dry_run:
        print(describe(units))
        print(f"{len(units)} unit(s)")
        return 0
    try:
        result = run_grid(units, args.out, address=args.address, num_cpus=args.num_cpus, storage=spec.storage,
                          max_retries=spec.max_retries, progress=not args.no_progress, spec=spec,
                          niceness=spec.niceness)
    except KeyboardInterrupt:  # run_grid has cancelled the units and said how to resume
        return 130
    print(result.summary())
    return 1 if result.failed else 0
