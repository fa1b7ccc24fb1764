"""``exotherm evaluate``: trained policies (and the PI baseline, DP, NMPC, safety wrappers) by the protocol."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from exotherm.cli.renamed import add_renamed
from exotherm.rundir import layout


def add_parser(sub: argparse._SubParsersAction) -> None:
    DEFAULT_EPISODES, DEFAULT_EVAL_SEED = 100, 1234  # = exotherm.experiments.evaluate's (not imported: heavy)
    p = sub.add_parser("evaluate", help="evaluate trained policies with the paper's protocol (and the PI baseline)")
    p.add_argument("run_dirs", nargs="*", metavar="RUN_DIR",
                   help="a run folder or a folder of run folders (every folder with progress.csv below it)")
    p.add_argument("--controller", action="append", default=[], metavar="MODULE:FACTORY|PATH.zip",
                   help="also evaluate your own controller: FACTORY() of an importable MODULE returns an object "
                   "with act(obs) (optional reset()) or a callable, or a Stable-Baselines3 model file; rows "
                   "<NAME>, in --out (repeatable)")
    p.add_argument("--name", default=None, help="with one --controller: its row name (default: FACTORY or the "
                   "file's stem)")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per seed (default: %(default)s)")
    p.add_argument("--eval-seed", type=int, default=DEFAULT_EVAL_SEED,
                   help="seed of the common scenario set (default: %(default)s)")
    p.add_argument("--out", default=None, help="folder that receives PI-baseline/, the PI controller's evaluation "
                   "(default: the first RUN_DIR, or its parent if it is a run folder itself)")
    p.add_argument("--force", action="store_true", help="re-evaluate runs already evaluated with these settings")
    p.add_argument("--oracle", default=None, metavar="ORACLE_DIR",
                   help="also evaluate the DP policies of an eval-mode `exotherm oracle` folder (rows DP-*)")
    p.add_argument("--shield", action="store_true",
                   help="also evaluate every run's policy behind the shield (the JAX action bound of the DP's safe "
                        "set, as in shielded training; rows <ALGO>+shield, in <run>/shield/eval/; docs/control.md, "
                        "'Shielded training')")
    p.add_argument("--nmpc", action="store_true",
                   help="also evaluate the NMPC (noisy measurement) and its oracle variant (rows NMPC, NMPC-oracle)")
    p.add_argument("--filter", action="store_true", dest="safety_filter",
                   help="also evaluate each algorithm's policies, the PI baseline and (with --nmpc) the NMPC behind "
                   "the filter (the predictive safety filter; rows <ALGO>+filter, PI+filter, NMPC+filter, in --out), "
                   "with the filter's interventions and the avoidable violations (docs/control.md)")
    p.add_argument("--filter-seeds", type=int, default=None, metavar="N",
                   help="with --filter: filter only the first N seeds of each algorithm (the filter costs "
                   "~1-10 ms per step; default: all seeds)")
    p.add_argument("--filter-boundary", default="dp", choices=("dp", "simulated"),
                   help="the filter's safe set: the DP's (default; which one: --safe-set) or the sufficient "
                   "jump-then-full-cooling set")
    p.add_argument("--filter-horizon", type=int, default=None, metavar="N",
                   help="with --filter: the filter's horizon in steps (default: 20, the setting of every filter row "
                   "in docs/results; 10 meets the speed target of docs/control.md, 'Filter speed')")
    p.add_argument("--safe-set", default=None, choices=("windowed", "robust"),
                   help="the DP's set the filter and the shield guard: 'windowed' (S_t of the task's disturbance "
                   "window, the step counted; default with the dp boundary) or 'robust' (time-blind, the jump at "
                   "any step: the earlier results)")
    p.add_argument("--filter-noise-sigmas", type=float, default=None, metavar="K",
                   help="with --filter: plan from the corner (C_A + K sigma, T + K sigma) of the measurement box "
                   "(default: 0, the measurement; docs/control.md, 'Not done yet')")
    p.add_argument("--window-margin", type=int, default=0, metavar="STEPS",
                   help="with --filter or --shield on the window-aware set: guard the task's disturbance window "
                   "widened by STEPS on each side (a plant whose window is uncertain; default: 0)")
    add_renamed(p, "--safety-filter", "--filter")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes for the rollouts of the Python controllers (NMPC, filters; results identical "
                   "for every N; default: %(default)s, the machine is often shared with training)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from exotherm.experiments.evaluate import evaluate_runs

    if not args.safety_filter and (args.filter_seeds is not None or args.filter_boundary != "dp"
                                   or args.filter_horizon is not None or args.filter_noise_sigmas is not None):
        raise ValueError("--filter-seeds, --filter-boundary, --filter-horizon and --filter-noise-sigmas need --filter")
    if args.window_margin and not (args.safety_filter or args.shield):
        raise ValueError("--window-margin needs --filter or --shield")
    if args.controller:  # users' controllers (experiments/own.py), then any runs
        _run_own(args)
        if not args.run_dirs:
            return 0
    elif not args.run_dirs:
        raise ValueError("give a RUN_DIR or a --controller")
    print(evaluate_runs(args.run_dirs, episodes=args.episodes, eval_seed=args.eval_seed, out=args.out,
                        force=args.force, oracle=args.oracle, nmpc=args.nmpc, shield=args.shield,
                        safety_filter=args.safety_filter, filter_seeds=args.filter_seeds,
                        filter_boundary=args.filter_boundary, workers=args.workers, safe_set=args.safe_set,
                        window_margin=args.window_margin, filter_noise_sigmas=args.filter_noise_sigmas or 0.0,
                        **({} if args.filter_horizon is None else {"filter_horizon": args.filter_horizon})).summary())
    return 0


def _run_own(args: argparse.Namespace) -> None:
    from exotherm.experiments.own import evaluate_own

    if args.name is not None and len(args.controller) > 1:
        raise ValueError("--name names one --controller; give one --controller per call to name each")
    if args.out is None and not args.run_dirs:
        raise ValueError("--out: give the folder of the study the controller joins (e.g. runs/quick/runs)")
    model = task = None
    if args.run_dirs:  # the runs' plant
        info = layout.read_run(layout.find_run_dirs(args.run_dirs)[0])
        model, task = info.model, info.task
    first = Path(args.run_dirs[0]) if args.run_dirs else None  # out as evaluate_runs takes it
    out = args.out or (first.parent if layout.is_run_dir(first) else first)
    for c in args.controller:
        res = evaluate_own(c, out, name=args.name, model=model, task=task, episodes=args.episodes,
                           eval_seed=args.eval_seed, oracle=args.oracle, safety_filter=args.safety_filter,
                           shield=args.shield, safe_set=args.safe_set, workers=args.workers,
                           window_margin=args.window_margin, filter_noise_sigmas=args.filter_noise_sigmas or 0.0,
                           progress=sys.stderr.isatty())
        print(f"{c}:\n{res.summary()}")
