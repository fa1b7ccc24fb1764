"""Solve times of the NMPC and of the predictive safety filter in closed loop (issue 12).

    .venv/bin/python benchmarks/mpc_throughput.py [--episodes 4] [--horizon 10] [--filter-horizon 20]
                                                  [--solver ipopt] [--no-filter] [--filter-boundary dp]
                                                  [--filter-fallbacks plan shield] [--filter-max-iter N]
                                                  [--filter-horizon 20 10]

Runs the NMPC (noisy observation) and the safety filter (proposal: the PI baseline, the
classical controller a filter would most often sit behind) on the first ``--episodes`` episodes of
the protocol's scenario set (eval seed 1234, 300 steps), one process, and prints per controller
the median / p99 / max wall time (and CPU time: other jobs on shared cores inflate the wall
time, not the CPU time) of one ``act`` (every NLP solve of that step included: the warm
start and, when the plan predicts a violation, the full-cooling rescue), the iteration counts and
the solver statuses, through the protocol's Python rollout
(:func:`exotherm.evaluation.protocol.rollout`, one process).  Target of issue 12 for the NMPC:
median <= 5 ms, p99 <= 30 ms.  One filter row per ``--filter-fallbacks`` entry, in one process on the same
scenarios: ``plan`` (the filter as it was: 100 iterations per solve, the last plan, else full cooling) beside
``shield`` (the default: capped solves, the shield's bound when one fails; one row per ``--filter-horizon``,
the plan row at the first), with the steps above T_hard (and
those of full cooling from step 0, which no controller avoids where it crosses).  Target of issue 19 for the
filter: median <= 2 ms, p99 <= 30 ms of CPU per step.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import Counter

import jax.numpy as jnp
import numpy as np

from exotherm.control.mpc import NMPC
from exotherm.evaluation.controllers import ModelBasedController, from_act, pi_baseline_numpy
from exotherm.evaluation.protocol import rollout
from exotherm.evaluation.scenarios import make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.safety import FILTER_HORIZON
from exotherm.safety.filter import FALLBACKS, FilteredController, make_safety_filter
from exotherm.safety.sets import FILTER_BOUNDARIES
from exotherm.task.config import TaskConfig


def filtered_pi(params: CSTRParams, task: TaskConfig, boundary: str = "dp", **kw: object) -> FilteredController:
    """The PI baseline behind the predictive safety filter (on the DP's safe set unless ``boundary``)."""
    return FilteredController(pi_baseline_numpy(params, task), make_safety_filter(params, task, boundary, **kw),
                              name="PI+filter")


def report(name: str, rows: dict, record: object, wall: float, hard: float) -> None:
    """One line: solve times (wall and CPU) of every step, iterations, fallbacks, statuses, mean return, the
    steps above T_hard [K] ``hard``."""
    t = np.asarray(record.solve_time, float) * 1e3
    c = np.asarray(record.cpu_time, float) * 1e3
    it = np.asarray(record.iterations, int)
    status = Counter(record.status)
    ret = rows["reward"].sum(1)
    print(f"{name}: {t.size} solves in {wall:.1f} s | solve ms median {np.median(t):.2f}"
          f"  p99 {np.percentile(t, 99):.1f}  max {t.max():.1f} | CPU ms median {np.median(c):.2f}"
          f"  p99 {np.percentile(c, 99):.1f}  max {c.max():.1f}"
          f" | iterations median {np.median(it):.0f}  p99 {np.percentile(it, 99):.0f}"
          f"  max {it.max()} | fallbacks {record.n_fallbacks} | return mean {ret.mean():.0f}"
          f" | steps > T_hard {int((rows['T'] > hard).sum())} | statuses {dict(status)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=10, help="N of the NMPC")
    ap.add_argument("--filter-horizon", type=int, nargs="+", default=[FILTER_HORIZON],
                    help="N of the safety filter; several: one shield-fallback row each (e.g. 20 10)")
    ap.add_argument("--filter-boundary", default="dp", choices=FILTER_BOUNDARIES, help="the filter's safe set")
    ap.add_argument("--solver", default="ipopt", choices=("ipopt", "sqpmethod"))
    ap.add_argument("--no-filter", action="store_true", help="time the NMPC only")
    ap.add_argument("--filter-fallbacks", nargs="+", default=["plan", "shield"], choices=FALLBACKS,
                    help="one filter row each: plan (as before) and shield (the default)")
    ap.add_argument("--filter-max-iter", type=int, default=None,
                    help="IPOPT iterations per solve of the shield-fallback rows (default: the filter's cap)")
    args = ap.parse_args()
    params, task = CSTRParams(), TaskConfig(mode="eval")
    sc = make_scenarios(1234, args.episodes, task)
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; NMPC N = {args.horizon}, "
          f"filter N = {' and '.join(map(str, args.filter_horizon))} on the {args.filter_boundary} set, "
          f"solver {args.solver}, {args.episodes} episodes x {task.horizon} steps")
    nmpc = NMPC(params, task, horizon=args.horizon, solver=args.solver)
    runs = [("NMPC", ModelBasedController("NMPC", nmpc), nmpc.record)]
    for fb in [] if args.no_filter else args.filter_fallbacks:
        kw = {"max_iter": args.filter_max_iter} if fb == "shield" and args.filter_max_iter is not None else {}
        for n in args.filter_horizon if fb == "shield" else args.filter_horizon[:1]:
            f = filtered_pi(params, task, args.filter_boundary, horizon=n, solver=args.solver, fallback=fb, **kw)
            runs.append((f"filter(PI) fallback {fb}, max_iter {f.safety_filter.max_iter}, N {n}", f, f.record))
    cool = rollout(from_act("cool", lambda obs: -jnp.ones((obs.shape[0], 1), jnp.float32)), sc, params, task)
    print(f"full cooling from step 0: steps > T_hard {int((cool['T'] > task.hard_limit).sum())}")
    for name, ctrl, record in runs:  # one process: the records of the controllers hold every solve
        t0 = time.perf_counter()
        rows = rollout(ctrl, sc, params, task)
        report(name, rows, record, time.perf_counter() - t0, task.hard_limit)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
