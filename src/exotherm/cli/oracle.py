"""``exotherm oracle``: the exact optimum of the task by dynamic programming (and the CMDP frontier)."""

from __future__ import annotations

import argparse
import sys

from exotherm.oracle.frontier import DEFAULT_LAMBDAS
from exotherm.oracle.grid import Resolution
from exotherm.runconfig import DEFAULT_COST_LIMIT


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("oracle", help="the exact optimum of the task by dynamic programming (and the CMDP frontier)")
    p.add_argument("--objective", choices=["cost", "reward", "lagrangian"], default="lagrangian",
                   help="min E[C], max E[R], or max E[R - lambda C] for each --lambdas (the frontier)")
    p.add_argument("--mode", choices=["train", "eval"], default="train")
    p.add_argument("--lambdas", default=None, metavar="L1,L2,...",
                   help="Lagrange multipliers (default: 0 and 24 values from 0.01 to 1e4, log-spaced)")
    p.add_argument("--cost-limit", type=float, default=DEFAULT_COST_LIMIT,
                   help="d of the frontier's best reward (default: %(default)s)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set a task or model field, e.g. --set task.termination_cost_rate=45 (repeatable)")
    p.add_argument("--n-ca", type=int, default=61, help="C_A grid points (default: %(default)s)")
    p.add_argument("--dT", type=float, default=0.5, help="T grid spacing up to T_hard [K] (default: %(default)s)")
    p.add_argument("--n-actions", type=int, default=41, help="uniform action levels (default: %(default)s)")
    p.add_argument("--rollouts", type=int, default=200,
                   help="episodes (true state, no noise) of the cost- and reward-optimal policies whose realised "
                        "sums, lengths and terminations go into summary.json; 0: none (default: %(default)s)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exotherm.experiments.oracle import run_oracle

    lambdas = DEFAULT_LAMBDAS
    if args.lambdas is not None:
        try:
            lambdas = [float(x) for x in args.lambdas.split(",") if x.strip()]
        except ValueError:
            raise ValueError(f"--lambdas must be comma-separated numbers, got {args.lambdas!r}") from None
    res = Resolution(n_ca=args.n_ca, dT=args.dT, dT_hot=3 * args.dT, n_actions=args.n_actions)
    result = run_oracle(args.objective, args.mode, args.out, lambdas=lambdas, overrides=args.set,
                        resolution=res, cost_limit=args.cost_limit, rollouts=args.rollouts,
                        progress=lambda msg: print(f"oracle: {msg}", file=sys.stderr, flush=True))
    if len(result.points) > 1:
        from exotherm.reports.figures import save_figure
        from exotherm.reports.frontier import figure_frontier

        fig = figure_frontier({args.mode: result.points}, cost_limit=args.cost_limit)
        save_figure(fig, result.out, "figure_frontier")
    print(result.text())
    return 0
