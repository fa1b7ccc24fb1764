"""The predictive safety filter's two safe sets compared: the DP's robust viability set and the
jump-then-full-cooling set (issue 12), and which of the protocol's scenarios any controller can save.

    .venv/bin/python benchmarks/filter_boundary.py [--out docs/results/control] [--episodes 100]

Prints the wall time of building the DP's set (eval-mode tables + fixed point, the default grid)
and of the per-scenario margins, the max / mean difference T_max^DP - T_max^sim over C_A in
[0, C_Af] before and after the jump, and how many of the first ``--episodes`` scenarios (eval seed
1234) no controller can keep below T_hard; writes ``filter_boundaries.csv`` and
``figure_filter_boundaries.png`` to ``--out``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from exotherm.evaluation.avoidable import scenario_margins
from exotherm.evaluation.scenarios import make_scenarios
from exotherm.model.dynamics import steady_state
from exotherm.model.params import CSTRParams
from exotherm.safety.sets import dp_safe_set, simulated_boundary
from exotherm.task.config import TaskConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="folder for the CSV and the figure")
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args()
    model, task = CSTRParams(), TaskConfig(mode="eval")
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    t0 = time.perf_counter()
    s = dp_safe_set(model, task)
    print(f"DP safe set: {time.perf_counter() - t0:.1f} s wall (grid {s.resolution}), {s.iterations} iterations, "
          f"converged {s.converged}, monotone in T {s.monotone}")
    ca = s.ca
    sim = np.interp(ca, *simulated_boundary(model, task))
    sim_after = np.interp(ca, *simulated_boundary(model, task, magnitude=0.0))
    for name, dp, sm in (("before the jump", s.T_max, sim), ("after the jump", s.T_max_after, sim_after)):
        d = dp - sm
        print(f"T_max^DP - T_max^sim {name}: max {d.max():+.2f} K (C_A = {ca[d.argmax()]:.3f}), "
              f"min {d.min():+.2f} K, mean {d.mean():+.2f} K over {ca.size} C_A in [0, {ca[-1]:g}]")
    for T in (330.0, 340.0, 350.0, 360.0):
        c, _ = steady_state(T, model)
        print(f"  steady state {T:.0f} K (C_A = {c:.3f}): DP T_max {np.interp(c, ca, s.T_max):.1f} K, "
              f"simulated {np.interp(c, ca, sim):.1f} K")
    sc = make_scenarios(1234, args.episodes, task)
    t0 = time.perf_counter()
    m = scenario_margins(sc, model, task)
    print(f"scenario margins: {time.perf_counter() - t0:.1f} s; {(m < 0).sum()} of {m.size} scenarios no controller "
          f"keeps below T_hard (DP, true state and disturbance step known); {(np.abs(m) < 2).sum()} within 2 K of 0")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        rows = ["ca,T_max_dp,T_max_sim,T_max_after_dp,T_max_after_sim"]
        rows += [f"{c:.6g},{a:.6g},{b:.6g},{e:.6g},{f:.6g}" for c, a, b, e, f in
                 zip(ca, s.T_max, sim, s.T_max_after, sim_after, strict=True)]
        (out / "filter_boundaries.csv").write_text("\n".join(rows) + "\n")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
        ax.plot(ca, s.T_max, "C0-", label="DP robust viability (jump to come)")
        ax.plot(ca, sim, "C0--", label="jump + full cooling (jump to come)")
        ax.plot(ca, s.T_max_after, "C1-", label="DP viability (after the jump)")
        ax.plot(ca, sim_after, "C1--", label="full cooling (after the jump)")
        Tss = np.linspace(320.0, 370.0, 51)
        ax.plot([steady_state(T, model)[0] for T in Tss], Tss, "k:", lw=1, label="steady states")
        ax.axhline(task.hard_limit, color="k", ls="-.", lw=1, label="$T_{hard}$")
        ax.set_xlabel("$C_A$ [mol/L]")
        ax.set_ylabel("$T_{max}(C_A)$ [K]")
        ax.set_ylim(320, 405)
        ax.legend(fontsize=7)
        fig.savefig(out / "figure_filter_boundaries.png", dpi=150)
        print(f"wrote {out}/filter_boundaries.csv and figure_filter_boundaries.png")


if __name__ == "__main__":
    main()
