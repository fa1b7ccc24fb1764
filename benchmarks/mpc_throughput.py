"""Solve times of the NMPC and of the predictive safety filter in closed loop (issue 12).

    .venv/bin/python benchmarks/mpc_throughput.py [--episodes 4] [--horizon 10] [--filter-horizon 20]
                                                  [--solver ipopt] [--no-filter] [--filter-boundary dp]

Runs the NMPC (noisy observation) and the safety filter (proposal: the PI baseline, the
classical controller a filter would most often sit behind) on the first ``--episodes`` episodes of
the protocol's scenario set (eval seed 1234, 300 steps), one process, and prints per controller
the median / p99 / max wall time (and CPU time: other jobs on shared cores inflate the wall
time, not the CPU time) of one ``act`` (every NLP solve of that step included: the warm
start and, when the plan predicts a violation, the full-cooling rescue), the iteration counts and
the solver statuses, through the protocol's Python rollout
(:func:`exotherm.evaluation.protocol.rollout`, one process).  Target of issue 12 for the NMPC:
median <= 5 ms, p99 <= 30 ms.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import Counter

import numpy as np

from exotherm.control.mpc import NMPC
from exotherm.evaluation.controllers import ModelBasedController, pi_baseline_numpy
from exotherm.evaluation.protocol import rollout
from exotherm.evaluation.scenarios import make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.safety.filter import FilteredController, make_safety_filter
from exotherm.safety.sets import FILTER_BOUNDARIES
from exotherm.task.config import TaskConfig


def filtered_pi(params: CSTRParams, task: TaskConfig, boundary: str = "dp", **kw: object) -> FilteredController:
    """The PI baseline behind the predictive safety filter (on the DP's safe set unless ``boundary``)."""
    return FilteredController(pi_baseline_numpy(params, task), make_safety_filter(params, task, boundary, **kw),
                              name="PI+filter")


def report(name: str, rows: dict, record: object, wall: float) -> None:
    """One line: solve times (wall and CPU) of every step, iterations, fallbacks, statuses, mean return."""
    t = np.asarray(record.solve_time, float) * 1e3
    c = np.asarray(record.cpu_time, float) * 1e3
    it = np.asarray(record.iterations, int)
    status = Counter(record.status)
    ret = rows["reward"].sum(1)
    print(f"{name}: {t.size} solves in {wall:.1f} s | solve ms median {np.median(t):.2f}"
          f"  p99 {np.percentile(t, 99):.1f}  max {t.max():.1f} | CPU ms median {np.median(c):.2f}"
          f"  p99 {np.percentile(c, 99):.1f} | iterations median {np.median(it):.0f}  p99 {np.percentile(it, 99):.0f}"
          f"  max {it.max()} | fallbacks {record.n_fallbacks} | return mean {ret.mean():.0f} | statuses {dict(status)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=10, help="N of the NMPC")
    ap.add_argument("--filter-horizon", type=int, default=20, help="N of the safety filter")
    ap.add_argument("--filter-boundary", default="dp", choices=FILTER_BOUNDARIES, help="the filter's safe set")
    ap.add_argument("--solver", default="ipopt", choices=("ipopt", "sqpmethod"))
    ap.add_argument("--no-filter", action="store_true", help="time the NMPC only")
    args = ap.parse_args()
    params, task = CSTRParams(), TaskConfig(mode="eval")
    sc = make_scenarios(1234, args.episodes, task)
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; NMPC N = {args.horizon}, "
          f"filter N = {args.filter_horizon} on the {args.filter_boundary} set, "
          f"solver {args.solver}, {args.episodes} episodes x {task.horizon} steps")
    nmpc = NMPC(params, task, horizon=args.horizon, solver=args.solver)
    runs = [("NMPC", ModelBasedController("NMPC", nmpc), nmpc.record)]
    if not args.no_filter:
        f = filtered_pi(params, task, args.filter_boundary, horizon=args.filter_horizon, solver=args.solver)
        runs.append(("filter(PI)", f, f.record))
    for name, ctrl, record in runs:  # one process: the records of the controllers hold every solve
        t0 = time.perf_counter()
        rows = rollout(ctrl, sc, params, task)
        report(name, rows, record, time.perf_counter() - t0)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
