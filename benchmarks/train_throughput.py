"""Training throughput (rollout + update, Table 3 settings) per algorithm, 1 seed and 9 seeds vmapped.

    .venv/bin/python benchmarks/train_throughput.py [--algos PPO,PPOLag] [--epochs 3] [--seeds 1,9] \
        [--update both|fused|generic]

``--update``: the minibatch update the first-order algorithms run, the fused one
(:mod:`exotherm.algos.fused_update`, what training uses) or the generic reference
(:func:`exotherm.algos.common.minibatch_update`); ``both`` (default) measures each in turn in
this process and prints the ratio fused/generic of steps per CPU-second (``speedup``).  The
generic one is forced by making ``fused_update.can_fuse`` answer False and clearing JAX's
caches, so the epoch is traced and compiled again; an algorithm that never asks (PCPO, CPO:
critics-only minibatch loop) shows ``-``.

For each algorithm: env-steps/s of whole epochs (after a compile-and-warm-up epoch), and
the wall time implied for the paper's protocol (5 algorithms x 9 seeds x 6e6 steps) if
every algorithm ran at this algorithm's speed in one process.  ``steps/cpu-s`` divides by
the process's CPU time instead of wall time (robust when other jobs share the cores; on
an idle machine wall-clock steps/s can exceed it when XLA uses both cores).  KL early stopping
makes the cost per epoch data-dependent; the measured epochs are from the start of
training, so the number of update passes is reported too (Train/StopIter).

APG (``--algos PPO,APG``) runs its own engine (:mod:`exotherm.algos.apg`): its steps are simulated env
steps, forward and backward (every window is simulated and differentiated), with APG.yaml's settings.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any
from unittest import mock

import jax
import numpy as np

from exotherm.algos import fused_update, registry
from exotherm.algos.engine import Engine
from exotherm.experiments.train import resolve_config

PROTOCOL_STEPS = 5 * 9 * 6e6


def measure(algo: str, n_seeds: int, epochs: int, overrides: dict) -> dict:
    cfg = resolve_config(algo, list(range(n_seeds)), None, overrides)
    if registry.spec(algo).family == "analytic-gradient":
        from exotherm.algos.apg import APGEngine

        eng: Any = APGEngine(cfg)
    else:
        eng = Engine(cfg)
    t = time.perf_counter()
    carry = eng.init(list(range(n_seeds)))
    carry, m = eng.epoch(carry)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t
    times, cpus, stops = [], [], []
    for _ in range(epochs):
        t, tc = time.perf_counter(), time.process_time()
        carry, m = eng.epoch(carry)
        m = jax.device_get(m)
        times.append(time.perf_counter() - t)
        cpus.append(time.process_time() - tc)
        stops.append(float(np.mean(m["Train/StopIter"])) if "Train/StopIter" in m else float("nan"))
    spe = cfg.algo_cfgs.steps_per_epoch
    sps = n_seeds * spe * len(times) / sum(times)
    cps = n_seeds * spe * len(cpus) / sum(cpus)
    return {"algo": algo, "seeds": n_seeds, "steps_per_s": sps, "steps_per_cpu_s": cps,
            "epoch_s": float(np.mean(times)),
            "first_epoch_s": compile_s, "stop_iter": float(np.mean(stops))}


def measure_update(algo: str, n_seeds: int, epochs: int, overrides: dict, fused: bool) -> tuple[dict, bool]:
    """:func:`measure` with the fused or the generic minibatch update, and whether ``algo`` has that choice."""
    asked = []
    real = fused_update.can_fuse

    def can_fuse(*args, **kwargs):
        asked.append(True)
        return fused and real(*args, **kwargs)

    jax.clear_caches()  # engines with equal configs share compiled epochs: trace this one anew
    with mock.patch.object(fused_update, "can_fuse", can_fuse):
        r = measure(algo, n_seeds, epochs, overrides)
    return r, bool(asked)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", default=",".join(registry.rl_names()))
    ap.add_argument("--seeds", default="1,9")
    ap.add_argument("--epochs", type=int, default=3, help="timed epochs after the first")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    ap.add_argument("--update", choices=("both", "fused", "generic"), default="both",
                    help="minibatch update of the first-order algorithms (default: both, with their ratio)")
    args = ap.parse_args()
    overrides = dict(s.split("=", 1) for s in args.set)
    modes = {"both": (True, False), "fused": (True,), "generic": (False,)}[args.update]
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPUs; Table 3 settings"
          + (f", overrides {overrides}" if overrides else ""))
    print(f"{'algo':8s} {'update':7s} {'seeds':>5s} {'steps/s':>9s} {'steps/cpu-s':>11s} {'epoch s':>8s} "
          f"{'1st epoch s':>11s} {'passes':>6s} {'protocol h':>10s} {'speedup':>7s}")
    for algo in args.algos.split(","):
        for n in (int(s) for s in args.seeds.split(",")):
            done: dict[bool, dict] = {}
            for fused in modes:
                r, applies = measure_update(algo, n, args.epochs, overrides, fused)
                if not applies:  # no fused/generic choice: one measurement is all there is
                    label, ratio = "-", "-"
                else:
                    done[fused] = r
                    label = "fused" if fused else "generic"
                    ratio = (f"{done[True]['steps_per_cpu_s'] / done[False]['steps_per_cpu_s']:7.2f}"
                             if len(done) == 2 else "")
                hours = PROTOCOL_STEPS / r["steps_per_s"] / 3600
                print(f"{algo:8s} {label:7s} {n:5d} {r['steps_per_s']:9,.0f} {r['steps_per_cpu_s']:11,.0f} "
                      f"{r['epoch_s']:8.2f} {r['first_epoch_s']:11.1f} {r['stop_iter']:6.1f} {hours:10.2f} "
                      f"{ratio:>7s}", flush=True)
                if label == "-":
                    break


if __name__ == "__main__":
    main()
