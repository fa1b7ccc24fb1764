"""The ``exotherm`` command line: one subcommand per module under experiments/ and reports/."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="run one episode with a built-in controller and plot it")
    p.add_argument("--controller", choices=["pi", "p", "open-loop"], default="pi",
                   help="PI or P control of T through the coolant, or a fixed coolant temperature")
    p.add_argument("--coolant", type=float, default=None,
                   help="coolant temperature [K] for --controller open-loop (default: the steady-state value)")
    p.add_argument("--gain", type=float, default=5.0, help="proportional gain [K coolant per K error]")
    p.add_argument("--integral-time", type=float, default=2.0, help="integral time [min] of the PI controller")
    p.add_argument("--seed", type=int, default=0, help="episode seed")
    p.add_argument("--mode", choices=["train", "eval"], default="eval")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a model or task field, e.g. --set termination_penalty=100 (repeatable)")
    p.add_argument("--out", default="runs/simulate", help="output folder for the figure and the trajectory")
    p.set_defaults(func=_run_simulate)


def _run_simulate(args: argparse.Namespace) -> int:
    from exotherm.experiments.simulate import parse_overrides, simulate_episode

    overrides = parse_overrides(args.set)
    result = simulate_episode(controller=args.controller, coolant=args.coolant, gain=args.gain,
                              integral_time=args.integral_time, seed=args.seed, mode=args.mode,
                              out_dir=args.out, **overrides)
    print(result.summary())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exotherm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    try:  # the training engine registers its own subcommands
        from exotherm.experiments.train_cli import add_train_parser
    except ImportError:
        pass
    else:
        add_train_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad input: a clear message, no traceback
        print(f"exotherm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
