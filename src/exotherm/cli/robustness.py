"""``exotherm robustness``: every controller on perturbed plants, tables and figures."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robustness", help="every controller on perturbed plants (model mismatch, disturbance, "
                       "noise, initial states, actuator): tables and figures")
    p.add_argument("spec", metavar="SPEC.yaml",
                   help="the perturbations and controllers (docs/examples/robustness.yaml)")
    p.add_argument("--runs", nargs="+", default=[], metavar="DIR",
                   help="a run folder or a folder of run folders (every folder with progress.csv below it)")
    p.add_argument("--out", default=None, help="output folder (default: <first --runs folder>/robustness, "
                   "where `exotherm report` finds it)")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes per point and controller (default: the spec's episodes, else 30)")
    p.add_argument("--only", default=None, metavar="NAME[,NAME]",
                   help="evaluate only these controllers (as named in the table, e.g. NMPC,PPOLag+filter): "
                   "several processes can share one output folder")
    p.add_argument("--ray", action="store_true",
                   help="run the (point, controller) jobs as Ray tasks, through the sweep's runner (docs/scaling.md)")
    p.add_argument("--address", default=None,
                   help="with --ray: address of a running Ray cluster (default: start a local Ray instance)")
    p.add_argument("--num-cpus", type=int, default=None,
                   help="with --ray: CPUs of the local Ray instance (default: all cores); not with --address")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exotherm.experiments.robustness import run_robustness

    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f"--episodes must be a positive integer, got {args.episodes}")
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only is not None else None
    if only is not None and not only:
        raise ValueError(f"--only must name at least one controller, got {args.only!r}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise ValueError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    if not args.ray and (args.address is not None or args.num_cpus is not None):
        raise ValueError("--address and --num-cpus are Ray options: give --ray as well")
    if args.num_cpus is not None and args.address:
        raise ValueError("--num-cpus sizes a local Ray instance; it cannot be given with --address")
    try:
        result = run_robustness(args.spec, args.runs, out=args.out, episodes=args.episodes,
                                progress=not args.no_progress, only=only, ray=args.ray, address=args.address,
                                num_cpus=args.num_cpus)
    except KeyboardInterrupt:  # on Ray: the jobs are cancelled, a rerun resumes
        return 130
    print(result.summary())
    return 1 if result.failed else 0
