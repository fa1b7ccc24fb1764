"""Sweep throughput on a local Ray instance with 1 and 2 workers (CPUs), for docs/scaling.md.

    .venv/bin/python benchmarks/sweep_throughput.py [--workers 1 2] [--repeats 2] [--out docs/results/scaling]

The sweep: PPOLag at Table 3 settings (steps_per_epoch 5000, 40 update passes, minibatch 128)
for ``--epochs`` epochs, ``--seeds`` seeds in units of ``--seeds-per-unit`` (vmapped), a
cost-limit grid of ``--cost-limits``, each unit followed by the 100-episode evaluation, plus
the PI baseline job.  A warm-up sweep first fills JAX's persistent compilation cache, so the
timed sweeps measure training + evaluation + Ray's scheduling and worker start-up, not XLA
compilation (a cold sweep adds ~30 s of compilation per distinct config and worker).  Each
timed sweep starts a fresh Ray instance with ``num_cpus`` = workers (units request 1 CPU)
and writes into a fresh output root; Ray's own start-up is not counted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path


def spec(args: argparse.Namespace) -> dict:
    return {
        "name": "throughput",
        "algorithms": ["PPOLag"],
        "seeds": list(range(args.seeds)),
        "seeds_per_unit": args.seeds_per_unit,
        "total_steps": 5000 * args.epochs,
        "set": {"logger_cfgs.save_model_freq": args.epochs},
        "grid": {"cost_limit": list(args.cost_limits)},
        "evaluate": {"episodes": 100},
        "num_cpus": 1,
        "niceness": args.niceness,
    }


def run_once(args: argparse.Namespace, workers: int, out: Path, cache: Path) -> dict:
    import ray

    from exotherm.experiments import sweep as sw

    s = sw.load_spec(spec(args))
    units = sw.plan_units(s)
    ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"JAX_COMPILATION_CACHE_DIR": str(cache), **args.worker_env}})
    try:
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        r = sw.run_grid(units, out, storage="shared", progress=False, spec=s, niceness=s.niceness)
        wall = time.perf_counter() - t0
        load1 = os.getloadavg()
    finally:
        ray.shutdown()
    if r.failed:
        raise RuntimeError(f"units failed: {r.failed}")
    steps = sum(len(u.seeds) * u.epochs * 5000 for u in units)
    recs = [json.loads(u.record_path(r.out_root).read_text()) for u in units]
    cpu = sum(x["cpu_s"] for x in recs)
    return {"unit_wall_s_mean": sum(x["wall_s"] for x in recs) / len(recs),
            "unit_train_wall_s_mean": sum(x["train_wall_s"] for x in recs) / len(recs),
            "units_cpu_s": cpu, "cores_used": cpu / wall,
            "workers": workers, "wall_s": wall, "units": len(units), "jobs": len(units) + len(r.baselines),
            "env_steps": steps, "env_steps_per_s": steps / wall, "units_per_min": 60 * len(units) / wall,
            "loadavg_before": load0, "loadavg_after": load1}


def plot(sessions: list[tuple[str, list[dict]]], path: Path, note: str) -> None:
    """(a) sweep throughput vs workers, with the linear ideal; (b) the CPU the sweep's units got.

    ``sessions``: (label, results) of one benchmark run each, drawn in their own colour.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(7.6, 3.3), dpi=120)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ws_all: set[int] = set()
    for k, (label, results) in enumerate(sessions):
        c = colors[k % len(colors)]
        ws = sorted({r["workers"] for r in results})
        ws_all |= set(ws)

        def mean(key: str, results=results, ws=ws) -> np.ndarray:
            return np.array([np.mean([r[key] for r in results if r["workers"] == w]) for w in ws])

        for r in results:
            ax.plot(r["workers"], r["env_steps_per_s"] / 1e3, "o", color=c, alpha=0.4, ms=4)
            bx.plot(r["workers"], r["cores_used"], "o", color=c, alpha=0.4, ms=4)
        thr = mean("env_steps_per_s") / 1e3
        ax.plot(ws, thr, "-", color=c, label=label)
        ax.plot(ws, np.array(ws) / ws[0] * thr[0], ":", color=c, alpha=0.6)
        bx.plot(ws, mean("cores_used"), "-", color=c, label=label)
    ws = sorted(ws_all)
    bx.plot(ws, ws, "--", color="grey", label="cores requested")
    ax.set_title("(a) sweep throughput (train + eval); dotted: linear", fontsize=8)
    ax.set_ylabel("k env-steps/s")
    bx.set_title("(b) cores the units got (their CPU time / wall time)", fontsize=8)
    bx.set_ylabel("cores")
    for a in (ax, bx):
        a.set_xticks(ws)
        a.set_xlabel("Ray workers (CPUs of the local instance)")
        a.set_ylim(bottom=0)
        a.legend(fontsize=6, loc="upper left")
    fig.text(0.01, 0.01, note, fontsize=6, color="dimgrey")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def session_label(info: dict, k: int) -> str:
    loads = [r["loadavg_before"][0] for r in info["results"]]
    xla = ", XLA 1 thread" if info.get("worker_env", {}).get("XLA_FLAGS") else ""
    return f"session {k}: load {min(loads):.1f}-{max(loads):.1f}{xla}"


def _note(info: dict) -> str:
    results = info["results"]
    loads = [r["loadavg_before"][0] for r in results]
    return (f"{info['machine_short']} shared with other processes (1-min load avg {min(loads):.1f}-{max(loads):.1f} "
            f"before each run); compile cache warm; {results[0]['units']} units x {info['seeds_per_unit']} seed x "
            f"{info['unit_env_steps']} env steps; workers at nice {info['niceness']}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--seeds-per-unit", type=int, default=1)
    p.add_argument("--cost-limits", type=float, nargs="+", default=[40, 80])
    p.add_argument("--out", default="docs/results/scaling")
    p.add_argument("--niceness", type=int, default=0,
                   help="the Ray workers' nice level (Ray's default is 15; 0 = as exotherm train)")
    p.add_argument("--cache", default=None, help="JAX compilation cache folder to keep (default: a temporary one)")
    p.add_argument("--xla-single-thread", action="store_true",
                   help="run XLA single-threaded in the workers (XLA_FLAGS=--xla_cpu_multi_thread_eigen=false "
                        "intra_op_parallelism_threads=1)")
    p.add_argument("--plot-sessions", nargs="+", default=None, metavar="JSON",
                   help="only draw the figure of these earlier runs (their sweep_throughput.json) into --out")
    args = p.parse_args()
    if args.plot_sessions:
        plot_sessions(args.plot_sessions, Path(args.out) / "sweep_throughput.png")
        return
    args.worker_env = {}
    if args.xla_single_thread:
        args.worker_env["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"

    tmp = Path(tempfile.mkdtemp(prefix="exotherm-sweep-bench-"))
    cache = Path(args.cache) if args.cache else tmp / "jax-cache"
    try:
        t0 = time.perf_counter()
        warm = run_once(args, max(args.workers), tmp / "warmup", cache)
        print(f"warm-up (fills the compile cache, {warm['workers']} workers): {time.perf_counter() - t0:.1f} s")
        results = []
        for rep in range(args.repeats):
            for w in args.workers:
                out = tmp / f"w{w}-r{rep}"
                r = run_once(args, w, out, cache)
                shutil.rmtree(out, ignore_errors=True)
                results.append(r)
                print(f"workers {w} repeat {rep}: {r['wall_s']:.1f} s for {r['units']} units "
                      f"({r['env_steps']} env steps): {r['env_steps_per_s']:,.0f} env-steps/s, "
                      f"{r['units_per_min']:.2f} units/min; unit {r['unit_wall_s_mean']:.1f} s (train "
                      f"{r['unit_train_wall_s_mean']:.1f} s), cores used {r['cores_used']:.2f}; "
                      f"load avg {r['loadavg_before'][0]:.1f}"
                      f" -> {r['loadavg_after'][0]:.1f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = Path(args.out)
    info = {"machine": f"{os.cpu_count()} cores, {platform.platform()}, Python {platform.python_version()}",
            "machine_short": f"{os.cpu_count()} cores", "spec": spec(args), "seeds_per_unit": args.seeds_per_unit,
            "unit_env_steps": 5000 * args.epochs * args.seeds_per_unit, "niceness": args.niceness,
            "worker_env": args.worker_env,
            "warmup_s": warm["wall_s"], "results": results,
            "note": "other developers' processes were running on the same cores (see the load averages)"}
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_throughput.json").write_text(json.dumps(info, indent=2) + "\n")
    plot([(session_label(info, 1), results)], out / "sweep_throughput.png", _note(info))
    print(f"wrote {out / 'sweep_throughput.json'} and {out / 'sweep_throughput.png'}")


def plot_sessions(paths: list[str], out: Path) -> None:
    """One figure of several benchmark runs (their sweep_throughput.json files)."""
    infos = [json.loads(Path(p).read_text()) for p in paths]
    sessions = [(session_label(info, k), info["results"]) for k, info in enumerate(infos, 1)]
    first = infos[0]
    note = (f"2 cores shared with other developers' jobs (1-min load avg before each run in the legend); compile "
            f"cache warm; {first['results'][0]['units']} units x 1 seed x 50000 env steps; workers at nice 0")
    plot(sessions, out, note)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
