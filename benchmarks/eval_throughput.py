"""Wall time of the evaluation protocol: 9 seeds x 100 episodes x 300 steps of one algorithm.

    .venv/bin/python benchmarks/eval_throughput.py [--seeds 9] [--episodes 100]

Policies are [3, 32, 32, 1] tanh MLPs with random weights (the paper's architecture), stacked over
seeds and rolled out by one jitted, doubly vmapped function with the default (adaptive) integrator.
Prints the first call (compilation included) and the best of three warm calls.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from exotherm.evaluation import controllers, protocol, scenarios
from exotherm.model.params import CSTRParams
from exotherm.rundir import policy_file
from exotherm.task.config import TaskConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=9)
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args()
    task = scenarios.eval_task(TaskConfig())
    rng = np.random.default_rng(0)
    params = []
    for _ in range(args.seeds):
        sizes = [3, 32, 32, 1]
        layers = [{"w": rng.uniform(-1, 1, (a, b)).astype(np.float32) / np.sqrt(a),
                   "b": np.zeros(b, np.float32)} for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
        params.append({"mean": layers, "norm": {"mean": np.array([0.5, 360.0, 0.0], np.float32),
                                                "std": np.array([0.1, 10.0, 0.5], np.float32),
                                                "count": np.asarray(1000, np.int32)}})
    from functools import partial

    apply = partial(policy_file._mlp_policy_apply, "tanh", True)
    ctrl = controllers.from_apply("bench", apply, protocol.stack_params(params), n_seeds=args.seeds)
    scen = scenarios.make_scenarios(scenarios.DEFAULT_EVAL_SEED, args.episodes, task)
    t0 = time.perf_counter()
    rows = protocol.rollout(ctrl, scen, CSTRParams(), task)
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(3):
        t0 = time.perf_counter()
        rows = protocol.rollout(ctrl, scen, CSTRParams(), task)
        warm.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    for j in range(args.seeds):
        protocol.episodes_frame({k: v[j] for k, v in rows.items()}, scen, task, "bench", j, "bench")
    metrics = time.perf_counter() - t0
    steps = args.seeds * args.episodes * task.horizon
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; integrator {task.integrator}")
    print(f"{args.seeds} seeds x {args.episodes} episodes x {task.horizon} steps = {steps:,} env steps")
    print(f"first call (compile + run): {cold:.2f} s")
    print(f"warm call (best of 3):      {min(warm):.3f} s  ({steps / min(warm):,.0f} env steps/s)")
    print(f"metrics of all seeds:       {metrics:.3f} s")


if __name__ == "__main__":
    main()
