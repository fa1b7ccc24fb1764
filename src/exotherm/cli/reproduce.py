"""``exotherm reproduce``: the whole study in one command (train, evaluate, report), resumable."""

from __future__ import annotations

import argparse
import json
import sys

from exotherm.experiments.reproduce import PRESET_FIELDS, PRESETS, plan, preset_dict, reproduce, resolve_preset
from exotherm.experiments.reproduce import __doc__ as reproduce_doc


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="the whole study in one command: train, evaluate, report (resumable)",
                       description=reproduce_doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", required=True, metavar="NAME", help=f"one of: {', '.join(PRESETS)}")
    p.add_argument("--out", default=None, help="output folder (default: runs/<preset>)")
    p.add_argument("--algos", default=None, help="algorithms, e.g. PPO,PPOLag (default: the preset's)")
    p.add_argument("--seeds", default=None, help="seeds, e.g. 0-8 or 0,3,5 (default: the preset's)")
    p.add_argument("--total-steps", default=None, help="env steps per seed, e.g. 6e6 (default: the preset's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"a preset field ({', '.join(PRESET_FIELDS)}) or a config key of every algorithm "
                        "that has it (algo_cfgs.update_iters=10, task.termination_penalty=100, cost_limit=40); "
                        "repeatable")
    p.add_argument("--ray", action="store_true", help="run training + evaluation as Ray units (exotherm sweep's "
                   "machinery) on a local Ray instance or --address")
    p.add_argument("--address", default=None, help="a running Ray cluster (auto, HEAD:6379, ray://HEAD:10001)")
    p.add_argument("--dry-run", action="store_true", help="validate and show the resolved preset; write nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.dry_run:
        if args.address and not args.ray:
            raise ValueError("--address is the Ray cluster of --ray; give --ray too")
        p = resolve_preset(args.preset, args.set, args.algos, args.seeds, args.total_steps)
        _, units = plan(p, ray=args.ray)
        print(json.dumps(preset_dict(p), indent=2))
        for u in units:
            print(f"{u.uid}: {u.epochs} epochs of {u.algo}")
        return 0
    try:
        result = reproduce(args.preset, out=args.out, ray=args.ray, address=args.address, sets=args.set,
                           algos=args.algos, seeds=args.seeds, total_steps=args.total_steps,
                           progress=not args.no_progress)
    except RuntimeError as exc:  # a Ray unit failed
        print(f"exotherm reproduce: error: {exc}", file=sys.stderr)
        return 1
    print(result.summary())
    return 0
