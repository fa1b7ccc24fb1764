"""OmniSafe 0.5.0 training throughput on the CSTR (Table 3 settings), and the ratio JAX / OmniSafe.

    .venv/bin/python benchmarks/omnisafe_throughput.py [--algos PPO,PPOLag,PCPO,FOCOPS,P3O] [--epochs 2]
                                                      [--torch-threads 1] [--jax]

Each algorithm trains ``--epochs`` epochs of 5000 steps with OmniSafe in ``.venv-omnisafe``
(``make omnisafe``), one process, one environment, ``torch_threads`` threads, as
``exotherm train --backend omnisafe`` runs it.  Steps/s is ``steps_per_epoch / Time/Epoch``
from OmniSafe's own progress.csv, averaged over the epochs (rollout + update; the process
start, ~5-10 s of importing torch and OmniSafe, is reported apart).  OmniSafe has nothing to
compile, so every epoch counts.  With ``--jax`` the JAX engine is measured on the same config
(``benchmarks/train_throughput.py``'s ``measure``, 1 seed, after its compile epoch) and the
ratio JAX steps/s / OmniSafe steps/s is printed.

For the engine's benchmark: ``measure_omnisafe(algo, epochs)`` returns a dict with
``steps_per_s``; it needs only the main venv plus ``.venv-omnisafe``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from exotherm.algos import registry


def measure_omnisafe(algo: str, epochs: int = 2, torch_threads: int = 1, overrides: dict | None = None) -> dict:
    """OmniSafe env-steps/s of ``algo`` under the Table 3 config (``overrides`` as ``--set``)."""
    from exotherm.experiments.omnisafe_backend import resolve_config, train_omnisafe
    from exotherm.rundir.layout import read_progress

    overrides = dict(overrides or {})
    spe = resolve_config(algo, [0], None, overrides).algo_cfgs.steps_per_epoch
    with tempfile.TemporaryDirectory(prefix="omnisafe-bench-") as tmp:
        t = time.perf_counter()
        (run,) = train_omnisafe(algo, seeds=[0], out=tmp, total_steps=epochs * spe, overrides=overrides,
                                progress=False, torch_threads=torch_threads)
        wall = time.perf_counter() - t
        _, rows = read_progress(Path(run) / "progress.csv")
    epoch_s = [r["Time/Epoch"] for r in rows]
    stops = [r["Train/StopIter"] for r in rows if r.get("Train/StopIter") is not None]
    return {"algo": algo, "steps_per_s": spe * len(epoch_s) / sum(epoch_s), "epoch_s": sum(epoch_s) / len(epoch_s),
            "rollout_s": sum(r["Time/Rollout"] for r in rows) / len(rows),
            "update_s": sum(r["Time/Update"] for r in rows) / len(rows),
            "startup_s": wall - sum(epoch_s), "stop_iter": sum(stops) / len(stops) if stops else float("nan"),
            "epochs": len(rows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", default=",".join(registry.paper_five()))
    ap.add_argument("--epochs", type=int, default=2, help="OmniSafe epochs (of steps_per_epoch) per algorithm")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--jax", action="store_true", help="also measure the JAX engine (1 seed) and print the ratio")
    ap.add_argument("--jax-epochs", type=int, default=3, help="timed JAX epochs after the compile epoch")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (both)")
    args = ap.parse_args()
    overrides = dict(s.split("=", 1) for s in args.set)
    measure_jax = None
    if args.jax:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from train_throughput import measure as measure_jax  # the engine developer's benchmark
    print(f"OmniSafe 0.5.0 (.venv-omnisafe, torch_threads={args.torch_threads}), {os.cpu_count()} CPUs, "
          f"Table 3 settings" + (f", overrides {overrides}" if overrides else ""))
    head = f"{'algo':8s} {'omni steps/s':>12s} {'epoch s':>8s} {'rollout s':>9s} {'update s':>8s} {'passes':>6s}"
    if measure_jax:
        head += f" {'jax steps/s':>11s} {'jax/omni':>8s}"
    print(head, flush=True)
    for algo in args.algos.split(","):
        m = measure_omnisafe(algo, args.epochs, args.torch_threads, overrides)
        line = (f"{algo:8s} {m['steps_per_s']:12.0f} {m['epoch_s']:8.1f} {m['rollout_s']:9.1f} {m['update_s']:8.1f} "
                f"{m['stop_iter']:6.1f}")
        if measure_jax:
            j = measure_jax(algo, 1, args.jax_epochs, overrides)
            line += f" {j['steps_per_s']:11.0f} {j['steps_per_s'] / m['steps_per_s']:8.1f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
