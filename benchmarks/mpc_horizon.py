"""Closed-loop reward of the NMPC against its horizon N (issue 12: the choice of the default N).

    .venv/bin/python benchmarks/mpc_horizon.py [--episodes 10] [--horizons 5,10,20,30] [--oracle 20]

Every controller runs the same first ``--episodes`` episodes of the protocol's scenario set (eval
mode, eval seed 1234, 300 steps, the common noise sequences) through the Gymnasium env's
transition (the protocol's Python rollout, :func:`exotherm.evaluation.protocol.rollout`);
printed per controller: mean and median return, mean cost, mean steps above T_soft
and T_hard per episode, fallbacks, and the median / p99 CPU time of a step.  The PI baseline
(``exotherm.control.pid``), with ``--oracle N,..`` the oracle NMPC (true state and disturbance
step known) and with ``--filter N`` the PI baseline and the NMPC behind the predictive safety
filter run on the same scenarios (the CPU time is then the filter's solves).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from exotherm.control.mpc import NMPC, OracleNMPC
from exotherm.evaluation.controllers import OBSERVES_STATE, ModelBasedController, pi_baseline_numpy
from exotherm.evaluation.protocol import info_metrics, rollout
from exotherm.evaluation.scenarios import make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.safety.filter import FilteredController, make_safety_filter
from exotherm.safety.sets import FILTER_BOUNDARIES
from exotherm.task.config import TaskConfig


def line(name: str, rows: dict, record: object | None, task: TaskConfig, wall: float) -> str:
    ret, cost = rows["reward"].sum(1), rows["cost"].sum(1)
    soft = (rows["T"] > task.soft_limit).sum(1)
    hard = (rows["T"] > task.hard_limit).sum(1)
    out = (f"{name:<14} return mean {ret.mean():>10.0f}  median {np.median(ret):>10.0f} | cost mean {cost.mean():>7.0f}"
           f" | >T_soft {soft.mean():5.2f}  >T_hard {hard.mean():5.2f} steps/episode")
    if record is not None and record.cpu_time:
        c = np.asarray(record.cpu_time, float) * 1e3
        out += (f" | fallbacks {record.n_fallbacks:3d} | CPU ms/step median {np.median(c):5.2f}"
                f"  p99 {np.percentile(c, 99):6.1f}")
    info = info_metrics(rows)
    if "interventions" in info and "info_delta" in rows:
        iv = rows["info_intervened"] > 0
        out += (f" | interventions/episode {info['interventions'].mean():5.1f}, mean |da| "
                f"{rows['info_delta'][iv].mean() if iv.any() else 0.0:.3f}")
    return out + f" | {wall:.0f} s"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--horizons", default="5,10,20,30")
    ap.add_argument("--oracle", default="", help="also run the oracle NMPC with these N (comma-separated)")
    ap.add_argument("--filter", type=int, default=0,
                    help="also run PI and NMPC (N = the first of --horizons) behind the safety filter with this N")
    ap.add_argument("--filter-boundary", default="dp", choices=FILTER_BOUNDARIES, help="the filter's safe set")
    ap.add_argument("--workers", type=int, default=1, help="processes over episodes (CPU times then not printed)")
    args = ap.parse_args()
    params, task = CSTRParams(), TaskConfig(mode="eval")
    sc = make_scenarios(1234, args.episodes, task)
    print(f"{args.episodes} eval episodes (seed 1234) x {task.horizon} steps; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    t0 = time.perf_counter()
    rows = rollout(pi_baseline_numpy(params, task), sc, params, task)
    print(line("PI", rows, None, task, time.perf_counter() - t0), flush=True)
    runs = []
    for n in (int(h) for h in args.horizons.split(",")):
        m = NMPC(params, task, horizon=n)
        runs.append((f"NMPC N={n}", ModelBasedController(f"NMPC N={n}", m), m.record))
    for n in (int(h) for h in args.oracle.split(",") if h):
        m = OracleNMPC(params, task, horizon=n)
        runs.append((f"oracle N={n}", ModelBasedController(f"oracle N={n}", m, OBSERVES_STATE), m.record))
    if args.filter:
        n0 = int(args.horizons.split(",")[0])
        for name, policy in (("PI+filter", pi_baseline_numpy(params, task)),
                             ("NMPC+filter", ModelBasedController("NMPC", NMPC(params, task, horizon=n0)))):
            f = FilteredController(policy, make_safety_filter(params, task, args.filter_boundary, horizon=args.filter),
                                   name=name)
            runs.append((name, f, f.record))
    for name, ctrl, record in runs:
        t0 = time.perf_counter()
        rows = rollout(ctrl, sc, params, task, workers=args.workers)
        print(line(name, rows, record if args.workers == 1 else None, task, time.perf_counter() - t0), flush=True)


if __name__ == "__main__":
    main()
