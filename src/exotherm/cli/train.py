"""``exotherm train``: the command-line front of :func:`exotherm.experiments.train.train`.

    exotherm train --algo PPOLag --seeds 0-8 --total-steps 6e6 --set algo_cfgs.clip=0.2 --out runs/

Only argparse is imported at parser-build time; JAX loads when a job starts.
"""

from __future__ import annotations

import argparse
import sys

from exotherm.algos import registry  # no JAX: the names and specs only
from exotherm.cli.renamed import add_renamed


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a safe RL algorithm over seeds (vmapped), resumable",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", required=True,
                   help="algorithm, as OmniSafe spells it (DAgger, APG: exotherm's own): "
                        f"{', '.join(registry.all_names())}")
    p.add_argument("--seeds", default=None,
                   help="seeds, e.g. 0-8 or 0,3,5 (default: the config's train_cfgs.seeds)")
    p.add_argument("--total-steps", default=None,
                   help="environment steps per seed, e.g. 6e6 (default: the config's train_cfgs.total_steps)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set a config key, e.g. --set algo_cfgs.clip=0.2, --set task.observe_time=true or "
                        "--set cost_limit=40 (repeatable)")
    p.add_argument("--out", default=None,
                   help="root of the run folders (<out>/<algo>/seed-<s>); default runs (jax), runs/omnisafe (omnisafe)")
    p.add_argument("--backend", choices=["jax", "omnisafe"], default="jax",
                   help="jax: exotherm's engine; omnisafe: OmniSafe 0.5.0's own algorithms in .venv-omnisafe "
                        "(`make omnisafe`), one process per seed")
    p.add_argument("--torch-threads", type=int, default=1, help="torch threads per seed (omnisafe backend only)")
    p.add_argument("--shield", action="store_true",
                   help="train with the shield (the JAX action bound of the DP's safe set) in the loop "
                        "(= --set shield_cfgs.enabled=true; docs/control.md, 'Shielded training')")
    add_renamed(p, "--safety-filter", "--shield")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.shield:
        args.set = [*args.set, "shield_cfgs.enabled=true"]
    if args.backend == "omnisafe":
        return _run_train_omnisafe(args)
    if args.out is None:
        args.out = "runs"
    from exotherm.experiments.train import parse_seeds, parse_steps, train

    if args.total_steps is not None:
        parse_steps(args.total_steps)
    seeds = None if args.seeds is None else parse_seeds(args.seeds)  # None: the config's
    runs = train(args.algo, seeds=seeds, out=args.out, total_steps=args.total_steps, overrides=args.set,
                 progress=not args.no_progress)
    for r in runs:
        print(r)
    return 0


def _run_train_omnisafe(args: argparse.Namespace) -> int:
    from exotherm.experiments.omnisafe_backend import DEFAULT_OUT, train_omnisafe

    try:
        runs = train_omnisafe(args.algo, seeds=args.seeds, out=args.out or DEFAULT_OUT, total_steps=args.total_steps,
                              overrides=args.set, progress=not args.no_progress, torch_threads=args.torch_threads)
    except RuntimeError as exc:  # a seed's OmniSafe process failed: its log tail is in the message
        print(f"exotherm train: error: {exc}", file=sys.stderr)
        return 1
    for r in runs:
        print(r)
    return 0
