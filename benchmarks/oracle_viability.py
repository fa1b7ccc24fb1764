"""The robust viability set of the task (exotherm.oracle.viability) and what it says about the setpoint.

Prints, for the steady states at 330-365 K, whether T_hard stays avoidable (over all policies) from
the state the jump leaves (w1 >= 0 at T_ss + 20 K) and from the steady state with the jump still to
come at an unknown step (w0 >= 0); the fraction of initial states from which no policy avoids T_hard;
writes the boundary T_max(C_A) as CSV for the safety filter.

    .venv/bin/python benchmarks/oracle_viability.py [--out docs/results/oracle/viability.csv]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from exotherm.model.dynamics import steady_state
from exotherm.model.params import CSTRParams
from exotherm.oracle.dp import initial_states
from exotherm.oracle.grid import Resolution, bilinear
from exotherm.oracle.tables import build_tables
from exotherm.oracle.viability import robust_viability, windowed_viability
from exotherm.task.config import TaskConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None, help="CSV of the boundary (ca, T_max before the jump, T_max after)")
    args = ap.parse_args()
    model, task = CSTRParams(), TaskConfig(mode="eval")
    t0 = time.perf_counter()
    tables = build_tables(model, task, Resolution())
    v = robust_viability(tables)
    print(f"robust viability on the {tables.grid.shape[0]} x {tables.grid.shape[1]} eval grid: {v.iterations} "
          f"iterations, converged {v.converged}, {time.perf_counter() - t0:.1f} s")
    print(" T_ss [K]  C_A_ss   w0 at (C_A, T_ss) [K]   w1 at (C_A, T_ss + 20) [K]")
    for T in (330.0, 335.0, 340.0, 345.0, 350.0, 355.0, 360.0, 365.0):
        ca, _ = steady_state(T, model)
        i0, w0, _ = bilinear(tables.grid, np.array([ca]), np.array([T]))
        i1, w1, _ = bilinear(tables.grid, np.array([ca]), np.array([T + task.disturbance_magnitude]))
        m0, m1 = float((v.w0[i0] * w0).sum()), float((v.w1[i1] * w1).sum())
        print(f"  {T:6.1f}   {ca:.3f}   {m0:+9.2f} ({'viable' if m0 >= 0 else 'NOT viable'})"
              f"      {m1:+9.2f} ({'T_hard avoidable' if m1 >= 0 else 'T_hard unavoidable'})")
    ca0, T0 = initial_states(task)
    idx, w, _ = bilinear(tables.grid, ca0, T0)
    w0, w1 = windowed_viability(tables)
    w0_init, w1_init = (w0[idx] * w).sum(-1), (w1[idx] * w).sum(-1)
    print(f"initial states ({ca0.size} midpoints of the initial rectangle) from which no policy avoids T_hard "
          f"over the episode: {100 * np.mean(w1_init < 0):.1f}% even if no jump came, "
          f"{100 * np.mean(w0_init < 0):.1f}% for the worst jump step of the window {task.disturbance_steps}")
    print(" C_A    T_max before the jump [K]   T_max after [K]")
    for ca in (0.2, 0.3, 0.333, 0.4, 0.5, 0.6, 0.8, 1.0):
        j = int(np.argmin(np.abs(v.ca - ca)))
        print(f"  {v.ca[j]:.3f}   {v.T_max[j]:8.2f}   {v.T_max_after[j]:8.2f}")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        rows = ["ca,T_max_before_jump,T_max_after_jump"] + [f"{c:.6g},{a:.6g},{b:.6g}" for c, a, b in
                                                               zip(v.ca, v.T_max, v.T_max_after, strict=True)]
        out.write_text("\n".join(rows) + "\n")
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
