"""``exotherm train``: the command-line front of :func:`exotherm.experiments.train.train`.

    exotherm train --algo PPOLag --seeds 0-8 --total-steps 6e6 --set algo_cfgs.clip=0.2 --out runs/

Only argparse is imported at parser-build time; JAX loads when a job starts.
"""

from __future__ import annotations

import argparse

ALGOS = ("PPO", "PPOLag", "PCPO", "FOCOPS", "P3O", "CPO", "CPPOPID")


def add_train_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a safe RL algorithm over seeds (vmapped), resumable",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", required=True, help=f"algorithm, as OmniSafe spells it: {', '.join(ALGOS)}")
    p.add_argument("--seeds", default=None,
                   help="seeds, e.g. 0-8 or 0,3,5 (default: the config's train_cfgs.seeds)")
    p.add_argument("--total-steps", default=None,
                   help="environment steps per seed, e.g. 6e6 (default: the config's train_cfgs.total_steps)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config key, e.g. --set algo_cfgs.clip=0.2 (repeatable)")
    p.add_argument("--out", default="runs", help="root of the run folders (<out>/<algo>/seed-<s>)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> int:
    from exotherm.experiments.train import parse_seeds, parse_steps, train

    if args.total_steps is not None:
        parse_steps(args.total_steps)
    if args.seeds is None:
        from exotherm.algos import registry
        from exotherm.algos.config import load_config

        registry.check_name(args.algo)
        seeds = list(load_config(args.algo, args.set).train_cfgs.seeds)
    else:
        seeds = parse_seeds(args.seeds)
    runs = train(args.algo, seeds=seeds, out=args.out, total_steps=args.total_steps, overrides=args.set,
                 progress=not args.no_progress)
    for r in runs:
        print(r)
    return 0
