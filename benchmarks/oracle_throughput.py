"""Time, memory and grid convergence of the DP oracle.

For each mode: the transition tables and the cost, reward and a few Lagrangian objectives at
the default resolution and at one twice as fine on every axis (C_A points, T spacing, action
levels); prints seconds, peak memory and E[R], E[C] of each solution, and the relative change
between the two grids (the issue's criterion: <= 1%).

    .venv/bin/python benchmarks/oracle_throughput.py [--modes train,eval] [--lambdas 1,10,100] [--no-fine]
"""

from __future__ import annotations

import argparse
import resource
import time

from exotherm.model.params import CSTRParams
from exotherm.oracle import dp
from exotherm.oracle.grid import Resolution
from exotherm.oracle.tables import build_tables
from exotherm.task.config import TaskConfig


def peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def run(mode: str, res: Resolution, lambdas: list[float], rate: float) -> dict[str, tuple[float, float]]:
    task = TaskConfig(mode=mode, termination_cost_rate=rate)
    t0 = time.perf_counter()
    tables = build_tables(CSTRParams(), task, res)
    t_tab = time.perf_counter() - t0
    print(f"  grid {tables.grid.shape[0]} x {tables.grid.shape[1]} x {tables.actions.shape[1]} actions: "
          f"tables {t_tab:.1f} s, peak RSS {peak_gib():.2f} GiB")
    out = {}
    objs = [dp.objective("cost"), dp.objective("reward")] + [dp.objective("lagrangian", x) for x in lambdas]
    for obj in objs:
        t0 = time.perf_counter()
        sol = dp.solve(tables, task, obj)
        name = obj.name if obj.name != "lagrangian" else f"lambda={obj.lam:g}"
        out[name] = (sol.expected_reward, sol.expected_cost)
        print(f"  {name:>14}: E[R] = {sol.expected_reward:12.2f}  E[C] = {sol.expected_cost:9.3f}  "
              f"({time.perf_counter() - t0:.1f} s, peak RSS {peak_gib():.2f} GiB)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--modes", default="train,eval")
    ap.add_argument("--lambdas", default="1,10,100")
    ap.add_argument("--termination-cost-rate", type=float, default=0.0)
    ap.add_argument("--no-fine", action="store_true", help="only the default grid")
    args = ap.parse_args()
    lambdas = [float(x) for x in args.lambdas.split(",") if x]
    for mode in args.modes.split(","):
        print(f"{mode} mode, termination_cost_rate = {args.termination_cost_rate:g}")
        base = Resolution()
        print(" default grid")
        a = run(mode, base, lambdas, args.termination_cost_rate)
        if args.no_fine:
            continue
        print(" twice as fine")
        b = run(mode, base.refined(2), lambdas, args.termination_cost_rate)
        for k in a:
            (r0, c0), (r1, c1) = a[k], b[k]
            dr = abs(r1 - r0) / max(abs(r1), 1e-9)
            dc = abs(c1 - c0) / max(abs(c1), 1e-9)
            print(f"  change {k:>14}: E[R] {100 * dr:6.2f} %   E[C] {100 * dc:6.2f} %")


if __name__ == "__main__":
    main()
