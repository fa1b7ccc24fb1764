"""Solve times of the NMPC and of the predictive safety filter in closed loop (issue 12).

    .venv/bin/python benchmarks/mpc_throughput.py [--episodes 4] [--horizon 10] [--filter-horizon 20]
                                                  [--solver ipopt] [--no-filter]

Runs the NMPC (noisy observation) and the safety filter (proposal: the PI baseline, the
classical controller a filter would most often sit behind) on the first ``--episodes`` episodes of
the protocol's scenario set (eval seed 1234, 300 steps), one process, and prints per controller
the median / p99 / max wall time (and CPU time: other jobs on shared cores inflate the wall
time, not the CPU time) of one ``act`` (every NLP solve of that step included: the warm
start and, when the plan predicts a violation, the full-cooling rescue), the iteration counts and
the solver statuses.  Target of issue 12 for the NMPC: median <= 5 ms, p99 <= 30 ms.
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from collections import Counter

import numpy as np

from exotherm.control.mpc import NMPC, rollout_scenarios
from exotherm.control.pid import PIController
from exotherm.control.safety_filter import FilteredController, PredictiveSafetyFilter
from exotherm.experiments.evaluate import make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig


class PIPolicy:
    """The PI baseline as an ``act(obs)`` policy (for the filter's proposals)."""

    def __init__(self, params: CSTRParams, task: TaskConfig) -> None:
        self.pi = PIController.tuned(params, task.setpoint_T, task.dt)
        self.integral = 0.0

    def reset(self, **_: object) -> None:
        self.integral = 0.0

    def act(self, obs: np.ndarray) -> float:
        a, self.integral = self.pi.act(float(obs[1]), self.integral)
        return float(a)


def filtered_pi(params: CSTRParams, task: TaskConfig, **kw: object) -> FilteredController:
    return FilteredController(PIPolicy(params, task), PredictiveSafetyFilter(params, task, **kw))


def report(name: str, rows: dict, stats: dict, wall: float) -> None:
    t = np.concatenate([np.asarray(s, float) for s in stats["solve_time"]]) * 1e3
    c = np.concatenate([np.asarray(s, float) for s in stats["cpu_time"]]) * 1e3
    it = np.concatenate([np.asarray(s, int) for s in stats["iterations"]])
    fb = int(sum(map(sum, stats["fallback"])))
    status = Counter(s for ep in stats["status"] for s in ep)
    ret = rows["reward"].sum(1)
    print(f"{name}: {t.size} solves in {wall:.1f} s | solve ms median {np.median(t):.2f}"
          f"  p99 {np.percentile(t, 99):.1f}  max {t.max():.1f} | CPU ms median {np.median(c):.2f}"
          f"  p99 {np.percentile(c, 99):.1f} | iterations median {np.median(it):.0f}  p99 {np.percentile(it, 99):.0f}"
          f"  max {it.max()} | fallbacks {fb} | return mean {ret.mean():.0f} | statuses {dict(status)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=10, help="N of the NMPC")
    ap.add_argument("--filter-horizon", type=int, default=20, help="N of the safety filter")
    ap.add_argument("--solver", default="ipopt", choices=("ipopt", "sqpmethod"))
    ap.add_argument("--no-filter", action="store_true", help="time the NMPC only")
    args = ap.parse_args()
    params, task = CSTRParams(), TaskConfig(mode="eval")
    sc = make_scenarios(1234, args.episodes, task)
    scen = (sc.ca0, sc.T0, sc.disturbance_step, sc.noise)
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; NMPC N = {args.horizon}, "
          f"filter N = {args.filter_horizon}, "
          f"solver {args.solver}, {args.episodes} episodes x {task.horizon} steps")
    runs = [("NMPC", functools.partial(NMPC, params, task, horizon=args.horizon, solver=args.solver))]
    if not args.no_filter:
        runs.append(("filter(PI)", functools.partial(filtered_pi, params, task, horizon=args.filter_horizon,
                                                       solver=args.solver)))
    for name, factory in runs:
        t0 = time.perf_counter()
        rows, stats = rollout_scenarios(factory, *scen, params, task)
        report(name, rows, stats, time.perf_counter() - t0)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
