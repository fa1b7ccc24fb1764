"""``exotherm simulate``: one episode under a classical controller, with a figure."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="run one episode with a built-in controller and plot it")
    p.add_argument("--controller", choices=["pi", "p", "open-loop"], default="pi",
                   help="PI or P control of T through the coolant, or a fixed coolant temperature")
    p.add_argument("--coolant", type=float, default=None,
                   help="coolant temperature [K] for --controller open-loop (default: the steady-state value)")
    p.add_argument("--gain", type=float, default=5.0, help="proportional gain [K coolant per K error]")
    p.add_argument("--integral-time", type=float, default=2.0, help="integral time [min] of the PI controller")
    p.add_argument("--seed", type=int, default=0, help="episode seed")
    p.add_argument("--mode", choices=["train", "eval"], default="eval")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set a task or model field, e.g. --set task.termination_penalty=100 (repeatable)")
    p.add_argument("--out", default="runs/simulate", help="output folder for the figure and the trajectory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exotherm.experiments.simulate import simulate_episode

    result = simulate_episode(controller=args.controller, coolant=args.coolant, gain=args.gain,
                              integral_time=args.integral_time, seed=args.seed, mode=args.mode,
                              out_dir=args.out, sets=args.set)
    print(result.summary())
    return 0
