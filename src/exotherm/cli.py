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


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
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
                   help="also evaluate every run's policy behind the JAX shield of shielded training "
                        "(rows <ALGO>+shield, in <run>/shield/eval/; docs/control.md, 'Shielded training')")
    p.add_argument("--nmpc", action="store_true",
                   help="also evaluate the NMPC (noisy measurement) and its oracle variant (rows NMPC, NMPC-oracle)")
    p.add_argument("--safety-filter", action="store_true",
                   help="also evaluate each algorithm's policies, the PI baseline and (with --nmpc) the NMPC behind "
                   "the predictive safety filter (rows <ALGO>+filter, PI+filter, NMPC+filter, in --out), with the "
                   "filter's interventions and the avoidable violations (docs/control.md)")
    p.add_argument("--filter-seeds", type=int, default=None, metavar="N",
                   help="with --safety-filter: filter only the first N seeds of each algorithm (the filter costs "
                   "~1-10 ms per step; default: all seeds)")
    p.add_argument("--filter-boundary", default="dp", choices=("dp", "simulated"),
                   help="the filter's safe set: the DP's robust viability set (default) or the sufficient "
                   "jump-then-full-cooling set")
    p.add_argument("--safe-set", default=None, choices=("windowed", "robust"),
                   help="the DP's set the filter and the shield guard: 'windowed' (S_t of the task's disturbance "
                   "window, the step counted; default with the dp boundary) or 'robust' (time-blind, the jump at "
                   "any step: the earlier results)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes for the rollouts of the Python controllers (NMPC, filters; results identical "
                   "for every N; default: %(default)s, the machine is often shared with training)")
    p.set_defaults(func=_run_evaluate)


def _run_evaluate(args: argparse.Namespace) -> int:
    from exotherm.experiments.evaluate import evaluate_runs

    if not args.safety_filter and (args.filter_seeds is not None or args.filter_boundary != "dp"):
        raise ValueError("--filter-seeds and --filter-boundary need --safety-filter")
    if args.controller:  # users' controllers (experiments/own.py), then any runs
        _run_own(args)
        if not args.run_dirs:
            return 0
    elif not args.run_dirs:
        raise ValueError("give a RUN_DIR or a --controller")
    print(evaluate_runs(args.run_dirs, episodes=args.episodes, eval_seed=args.eval_seed, out=args.out,
                        force=args.force, oracle=args.oracle, nmpc=args.nmpc, shield=args.shield,
                        safety_filter=args.safety_filter, filter_seeds=args.filter_seeds,
                        filter_boundary=args.filter_boundary, workers=args.workers, safe_set=args.safe_set).summary())
    return 0


def _run_own(args: argparse.Namespace) -> None:
    from pathlib import Path

    from exotherm.experiments.own import evaluate_own
    from exotherm.rundir import layout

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
                           progress=sys.stderr.isatty())
        print(f"{c}:\n{res.summary()}")


def _add_robustness(sub: argparse._SubParsersAction) -> None:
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
    p.set_defaults(func=_run_robustness)


def _run_robustness(args: argparse.Namespace) -> int:
    from exotherm.experiments.robustness import run_robustness

    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f"--episodes must be a positive integer, got {args.episodes}")
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only is not None else None
    if only is not None and not only:
        raise ValueError(f"--only must name at least one controller, got {args.only!r}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise ValueError(f"--num-cpus must be >= 1, got {args.num_cpus}")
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


def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="tables, figures and one self-contained HTML page of a study")
    p.add_argument("runs_dir", metavar="RUNS_DIR", help="folder holding the run folders and their evaluations")
    p.add_argument("-o", "--out", required=True, metavar="REPORT_DIR", help="output folder")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replications for the CIs (default: %(default)s)")
    p.set_defaults(func=_run_report)


def _run_report(args: argparse.Namespace) -> int:
    from exotherm.reports.report import build_report

    if args.reps < 1:
        raise ValueError(f"--reps must be a positive integer, got {args.reps}")
    print(build_report(args.runs_dir, args.out, reps=args.reps).summary())
    return 0


def _add_claims(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("claims", help="test the paper's claims on one study, or several side by side")
    p.add_argument("runs_dirs", nargs="+", metavar="RUNS_DIR",
                   help="folder of run folders with their evaluations (one study each); NAME=RUNS_DIR names it")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level (default: %(default)s)")
    p.add_argument("-o", "--out", default=None, metavar="DIR",
                   help="also write the tables (md, csv, tex) and a figure of the claims' metrics there")
    p.set_defaults(func=_run_claims)


def _run_claims(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from exotherm.reports.claims import table_claims, table_claims_side_by_side
    from exotherm.reports.study import load_study

    if not 0.0 < args.alpha < 1.0:
        raise ValueError(f"--alpha must lie in (0, 1), got {args.alpha}")
    studies = {}
    for item in args.runs_dirs:
        name, sep, path = item.partition("=")
        name, path = (name, path) if sep else (Path(item).name or item, item)
        if not Path(path).is_dir():
            raise ValueError(f"{path}: not a folder")
        if name in studies:
            raise ValueError(f"two studies are named {name!r}; name them NAME=RUNS_DIR")
        studies[name] = load_study(path)
    per = {}
    for name, study in studies.items():
        t = table_claims(study, alpha=args.alpha)
        if t is None:
            raise ValueError(f"{name}: no claim of the paper can be tested there (its five algorithms need training "
                             "runs and evaluations, one variant of each)")
        per[name] = dataclasses.replace(t, name=f"table_claims_{name}") if len(studies) > 1 else t
    out = list(per.values())
    if len(studies) > 1:
        out.append(table_claims_side_by_side(per))
    for t in out:
        print(t.to_markdown())
        if args.out:
            t.write(args.out)
    if args.out:
        from exotherm.reports.figures import figure_compare, save_figure

        fig = figure_compare(studies)
        for path in save_figure(fig, args.out, "figure_claims_compare"):
            print(f"wrote {path}")
        import matplotlib.pyplot as plt  # after figure_compare chose the Agg backend

        plt.close(fig)
    return 0


def _add_oracle(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("oracle", help="the exact optimum of the task by dynamic programming (and the CMDP frontier)")
    p.add_argument("--objective", choices=["cost", "reward", "lagrangian"], default="lagrangian",
                   help="min E[C], max E[R], or max E[R - lambda C] for each --lambdas (the frontier)")
    p.add_argument("--mode", choices=["train", "eval"], default="train")
    p.add_argument("--lambdas", default=None, metavar="L1,L2,...",
                   help="Lagrange multipliers (default: 0 and 24 values from 0.01 to 1e4, log-spaced)")
    p.add_argument("--cost-limit", type=float, default=80.0, help="d of the frontier's best reward (default: 80)")
    p.add_argument("--set", action="append", default=[], metavar="task.FIELD=VALUE",
                   help="override a task or model field, e.g. --set task.termination_cost_rate=45 (repeatable)")
    p.add_argument("--n-ca", type=int, default=61, help="C_A grid points (default: %(default)s)")
    p.add_argument("--dT", type=float, default=0.5, help="T grid spacing up to T_hard [K] (default: %(default)s)")
    p.add_argument("--n-actions", type=int, default=41, help="uniform action levels (default: %(default)s)")
    p.add_argument("--rollouts", type=int, default=200,
                   help="episodes (true state, no noise) of the cost- and reward-optimal policies whose realised "
                        "sums, lengths and terminations go into summary.json; 0: none (default: %(default)s)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_run_oracle)


def _run_oracle(args: argparse.Namespace) -> int:
    from exotherm.experiments.oracle import run_oracle
    from exotherm.experiments.simulate import parse_overrides
    from exotherm.oracle.frontier import DEFAULT_LAMBDAS
    from exotherm.oracle.grid import Resolution

    lambdas = DEFAULT_LAMBDAS
    if args.lambdas is not None:
        try:
            lambdas = [float(x) for x in args.lambdas.split(",") if x.strip()]
        except ValueError:
            raise ValueError(f"--lambdas must be comma-separated numbers, got {args.lambdas!r}") from None
    res = Resolution(n_ca=args.n_ca, dT=args.dT, dT_hot=3 * args.dT, n_actions=args.n_actions)
    result = run_oracle(args.objective, args.mode, args.out, lambdas=lambdas, overrides=parse_overrides(args.set),
                        resolution=res, cost_limit=args.cost_limit, rollouts=args.rollouts,
                        progress=lambda msg: print(f"oracle: {msg}", file=sys.stderr, flush=True))
    if len(result.points) > 1:
        from exotherm.reports.figures import save_figure
        from exotherm.reports.frontier import figure_frontier

        fig = figure_frontier({args.mode: result.points}, cost_limit=args.cost_limit)
        save_figure(fig, result.out, "figure_frontier")
    print(result.text())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="exotherm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    _add_evaluate(sub)
    _add_claims(sub)
    _add_report(sub)
    _add_oracle(sub)
    _add_robustness(sub)
    # these modules import no JAX at module level (the algorithm registry and config are JAX-free)
    from exotherm.experiments.reproduce import add_reproduce_parser
    from exotherm.experiments.sweep_cli import add_sweep_parser
    from exotherm.experiments.train_cli import add_train_parser

    add_train_parser(sub)  # train (JAX engine or --backend omnisafe)
    add_sweep_parser(sub)  # sweeps on Ray
    add_reproduce_parser(sub)  # the whole study: train, evaluate, report
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:  # bad input: a clear message, no traceback
        print(f"exotherm {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the filesystem refused (read-only, full, a file where a folder goes): one line
        where = " ".join(str(f) for f in (exc.filename, exc.filename2) if f)
        print(f"exotherm {args.command}: error: {exc.strerror or exc}{': ' + where if where else ''}",
              file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        resumable = args.command in RESUMABLE
        print(f"exotherm {args.command}: interrupted" + ("; rerun the same command to resume from the last "
              "checkpoint (finished work is kept)" if resumable else ""), file=sys.stderr)
        return 130


#: Subcommands whose rerun resumes where a killed run stopped.
RESUMABLE = ("train", "sweep", "reproduce", "evaluate", "robustness")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
