"""Closed-loop reward of the NMPC against its horizon N (issue 12: the choice of the default N).

    .venv/bin/python benchmarks/mpc_horizon.py [--episodes 10] [--horizons 5,10,20,30] [--oracle 20]

Every controller runs the same first ``--episodes`` episodes of the protocol's scenario set (eval
mode, eval seed 1234, 300 steps, the common noise sequences) through the Gymnasium env's
transition; printed per controller: mean and median return, mean cost, mean steps above T_soft
and T_hard per episode, fallbacks, and the median / p99 CPU time of a step.  The PI baseline
(``exotherm.control.pid``), with ``--oracle N,..`` the oracle NMPC (true state and disturbance
step known) and with ``--filter N`` the PI baseline and the NMPC behind the predictive safety
filter run on the same scenarios (the CPU time is then the filter's solves).
"""

from __future__ import annotations

import argparse
import functools
import os
import time

import numpy as np

from exotherm.control.mpc import NMPC, OracleNMPC, rollout_scenarios
from exotherm.control.safety_filter import FilteredController, PredictiveSafetyFilter
from exotherm.experiments.evaluate import make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

try:  # the PI policy of the throughput benchmark (run from the repository root or benchmarks/)
    from mpc_throughput import PIPolicy
except ImportError:  # pragma: no cover
    from benchmarks.mpc_throughput import PIPolicy


def filtered(policy: object, params: CSTRParams, task: TaskConfig, n: int) -> FilteredController:
    return FilteredController(policy, PredictiveSafetyFilter(params, task, horizon=n))


def line(name: str, rows: dict, stats: dict | None, task: TaskConfig, wall: float) -> str:
    ret, cost = rows["reward"].sum(1), rows["cost"].sum(1)
    soft = (rows["T"] > task.soft_limit).sum(1)
    hard = (rows["T"] > task.hard_limit).sum(1)
    out = (f"{name:<14} return mean {ret.mean():>10.0f}  median {np.median(ret):>10.0f} | cost mean {cost.mean():>7.0f}"
           f" | >T_soft {soft.mean():5.2f}  >T_hard {hard.mean():5.2f} steps/episode")
    if stats and stats["cpu_time"] and len(stats["cpu_time"][0]):
        c = np.concatenate([np.asarray(s, float) for s in stats["cpu_time"]]) * 1e3
        fb = int(sum(map(sum, stats["fallback"])))
        out += f" | fallbacks {fb:3d} | CPU ms/step median {np.median(c):5.2f}  p99 {np.percentile(c, 99):6.1f}"
    if stats and stats["intervened"] and len(stats["intervened"][0]):
        iv = np.array([sum(x) for x in stats["intervened"]])
        d = np.concatenate([np.asarray(dl)[np.asarray(ii, bool)] for dl, ii in zip(stats["delta"],
                                                                                  stats["intervened"], strict=True)])
        out += f" | interventions/episode {iv.mean():5.1f}, mean |da| {d.mean() if d.size else 0.0:.3f}"
    return out + f" | {wall:.0f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--horizons", default="5,10,20,30")
    ap.add_argument("--oracle", default="", help="also run the oracle NMPC with these N (comma-separated)")
    ap.add_argument("--filter", type=int, default=0,
                    help="also run PI and NMPC (N = the first of --horizons) behind the safety filter with this N")
    args = ap.parse_args()
    params, task = CSTRParams(), TaskConfig(mode="eval")
    sc = make_scenarios(1234, args.episodes, task)
    scen = (sc.ca0, sc.T0, sc.disturbance_step, sc.noise)
    print(f"{args.episodes} eval episodes (seed 1234) x {task.horizon} steps; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    t0 = time.perf_counter()
    rows, _ = rollout_scenarios(functools.partial(PIPolicy, params, task), *scen, params, task)
    print(line("PI", rows, None, task, time.perf_counter() - t0), flush=True)
    runs = [(f"NMPC N={n}", functools.partial(NMPC, params, task, horizon=n))
            for n in (int(h) for h in args.horizons.split(","))]
    for n in (int(h) for h in args.oracle.split(",") if h):
        runs.append((f"oracle N={n}", functools.partial(OracleNMPC, params, task, horizon=n)))
    if args.filter:
        n0 = int(args.horizons.split(",")[0])
        runs.append(("PI+filter", functools.partial(filtered, PIPolicy(params, task), params, task, args.filter)))
        runs.append(("NMPC+filter", functools.partial(filtered, NMPC(params, task, horizon=n0), params, task,
                                                       args.filter)))
    for name, factory in runs:
        t0 = time.perf_counter()
        rows, stats = rollout_scenarios(factory, *scen, params, task)
        print(line(name, rows, stats, task, time.perf_counter() - t0), flush=True)


if __name__ == "__main__":
    main()
