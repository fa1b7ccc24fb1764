"""A sweep over a real two-node Ray cluster on this machine, the worker node's raylet killed mid-sweep.

    .venv/bin/python benchmarks/ray_two_node.py [--workdir DIR] [--keep]

1. The reference: the same tiny sweep on a one-node local Ray instance (``exotherm sweep``).
2. ``ray start --head --num-cpus 1`` and ``ray start --address HEAD --num-cpus 1``, each with its
   own ``--temp-dir`` (and its own ``EXOTHERM_SWEEP_SCRATCH``), then ``exotherm sweep --address
   HEAD`` as a subprocess.
3. As soon as a unit on the worker has recorded its attempt and trained one epoch (its ``.attempts``
   file and a progress.csv row on disk), the worker node's raylet is killed by its pid (found by the
   worker's temp dir in its command line).
4. The sweep must end with exit status 0, every unit complete, and results identical to the
   reference: progress.csv (timings aside), policy.npz, the final checkpoint and the evaluation's
   episodes.parquet of every run folder, bit for bit.

Only processes this script started are stopped, each by its pid (never ``ray stop``, which would
stop every Ray instance of the user).  Prints one line per check; exit status = failed checks.
See docs/scaling.md, "Two nodes on one machine".
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

SPEC = {
    "name": "two-node",
    "algorithms": ["PPOLag"],
    "seeds": [0, 1, 2, 3],
    "seeds_per_unit": 1,  # four units: each node gets one at a time
    # 100 epochs: a unit runs for seconds even with a warm compile cache on an idle machine, so the kill
    # (once a unit on the worker has its attempt and an epoch on disk) lands in the middle of one (10 epochs
    # finished in under 3 s on an idle CI machine: the raylet then died after the sweep and nothing was retried)
    "total_steps": 20000,
    "set": {"algo_cfgs.steps_per_epoch": 200, "algo_cfgs.update_iters": 2, "logger_cfgs.save_model_freq": 1},
    "grid": {"lagrange_cfgs.cost_limit": [40]},
    "evaluate": {"episodes": 4, "horizon": 60},
    "max_retries": 3,
}
BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pids_with(text: str) -> list[int]:
    """Processes whose command line contains ``text`` (this script's temp dirs)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmd:
                out.append(int(d.name))
    return out


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def _running_unit(raylet: int) -> str | None:
    """The uid (``<algo>-<hash>/seeds-<..>``) of the sweep unit a worker process of this raylet runs (Ray
    titles it ray::<unit uid>), or None."""
    for pid in _children(raylet):
        try:
            title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace").strip()
        except OSError:
            continue
        if title.startswith("ray::") and "/seeds-" in title:
            return title[len("ray::"):].split()[0]
    return None


def _trained_an_epoch(out: Path, uid: str) -> bool:
    """Whether unit ``uid`` has recorded its attempt and written an epoch of every seed's progress.csv.

    Killing the node before the attempt is on disk would make Ray's retry count itself as attempt 1 (on a
    loaded machine the imports alone take longer than a fixed delay)."""
    folder, _, unit = uid.partition("/")
    seeds = unit.removeprefix("seeds-").split("_")
    if not (out / "runs" / folder / "units" / f"{unit}.attempts").exists():
        return False
    for seed in seeds:
        progress = list((out / "runs" / folder).glob(f"*/seed-{seed}/progress.csv"))
        try:
            if not progress or len(progress[0].read_text().splitlines()) < 2:
                return False
        except OSError:
            return False
    return True


def _kill(pids: list[int], sig: int = signal.SIGKILL) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def _ray_start(args: list[str], env: dict[str, str]) -> None:
    r = subprocess.run([str(BIN / "ray"), "start", *args, "--disable-usage-stats"], env=env, capture_output=True,
                       text=True, timeout=180, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"ray start {' '.join(args)} failed: {r.stderr[-800:]}")


def _rows(run: Path):
    from exotherm.rundir.layout import read_progress

    cols, rows = read_progress(run / "progress.csv")
    return cols, [{k: v for k, v in r.items() if not k.startswith("Time/")} for r in rows]


def _same(a: Path, b: Path) -> list[str]:
    """The differences between two run folders' results (empty: identical)."""
    import pandas as pd

    diff = []
    if _rows(a) != _rows(b):
        diff.append("progress.csv")
    epochs = SPEC["total_steps"] // SPEC["set"]["algo_cfgs.steps_per_epoch"]
    for name in ("policy.npz", f"checkpoints/epoch-{epochs:06d}.npz"):  # the final checkpoint
        with np.load(a / name) as za, np.load(b / name) as zb:
            if sorted(za.files) != sorted(zb.files) or any(not np.array_equal(za[k], zb[k]) for k in za.files):
                diff.append(name)
    ea = pd.read_parquet(io.BytesIO((a / "eval" / "episodes.parquet").read_bytes())).drop(columns=["run"])
    eb = pd.read_parquet(io.BytesIO((b / "eval" / "episodes.parquet").read_bytes())).drop(columns=["run"])
    if not ea.equals(eb):
        diff.append("eval/episodes.parquet")
    return diff


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", default=None, help="folder for the clusters, sweeps and logs (default: a temp dir); "
                    "keep it short: Ray's socket paths under it must stay below 107 characters")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    args = ap.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="exotherm-two-node-")).resolve()
    work.mkdir(parents=True, exist_ok=True)
    spec_file = work / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(SPEC))
    base_env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(work / "jax-cache"), RAY_DEDUP_LOGS="0")
    cluster_env = dict(base_env, RAY_AUTH_MODE="token")  # Ray 2.60: a node joins the head with its token
    exo = str(BIN / "exotherm")
    checks: list[tuple[str, bool, str]] = []
    t0 = time.time()

    # 1. the reference on one local node
    ref = subprocess.run([exo, "sweep", str(spec_file), "--out", str(work / "one-node"), "--num-cpus", "2",
                          "--no-progress"], env=dict(base_env, EXOTHERM_SWEEP_SCRATCH=str(work / "scratch-one")),
                         capture_output=True, text=True, timeout=1800, check=False)
    checks.append(("one-node sweep", ref.returncode == 0, f"exit {ref.returncode}, {time.time() - t0:.0f} s"))

    # 2. a head and a worker node, each with its own temp dir and scratch
    port = _free_port()
    head_tmp, worker_tmp = work / "ray-head", work / "ray-worker"
    started: list[str] = [str(head_tmp), str(worker_tmp)]
    try:
        _two_nodes(work, spec_file, port, head_tmp, worker_tmp, cluster_env, exo, checks)
    except Exception as exc:  # noqa: BLE001 (reported as a failed check, after the cleanup below)
        checks.append(("two-node run", False, f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"))
    finally:
        for text in started:  # the Ray processes of this script's two nodes, by pid
            _kill(_pids_with(text))
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    failed = 0
    for name, ok, obs in checks:
        failed += not ok
        print(f"{'OK  ' if ok else 'FAIL'}  {name:42s} | {obs}")
    print(f"{failed} failed check(s); work folder {work}{'' if args.keep else ' (removed)'}")
    return failed


def _two_nodes(work: Path, spec_file: Path, port: int, head_tmp: Path, worker_tmp: Path, cluster_env: dict,
               exo: str, checks: list) -> None:
    t1 = time.time()
    _ray_start(["--head", f"--port={port}", "--num-cpus=1", f"--temp-dir={head_tmp}", "--include-dashboard=false"],
               dict(cluster_env, EXOTHERM_SWEEP_SCRATCH=str(work / "scratch-head")))
    _ray_start([f"--address=127.0.0.1:{port}", "--num-cpus=1", f"--temp-dir={worker_tmp}"],
               dict(cluster_env, EXOTHERM_SWEEP_SCRATCH=str(work / "scratch-worker")))
    out = work / "two-node"
    log = open(work / "sweep-two-node.log", "w")  # noqa: SIM115 (closed below)
    sweep = subprocess.Popen([exo, "sweep", str(spec_file), "--address", f"127.0.0.1:{port}", "--out", str(out)],
                             env=cluster_env, stdout=log, stderr=subprocess.STDOUT)
    try:
        _kill_worker_and_check(work, out, worker_tmp, sweep, log, t1, checks)
    finally:
        if sweep.poll() is None:
            sweep.kill()


def _kill_worker_and_check(work: Path, out: Path, worker_tmp: Path, sweep: subprocess.Popen, log: io.TextIOBase,
                           t1: float, checks: list) -> None:
    # 3. kill the worker's raylet once a unit has trained an epoch
    raylets = [p for p in _pids_with(str(worker_tmp))
               if Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")[0].endswith(b"/raylet")]
    killed, deadline = None, time.time() + 1200
    while killed is None and sweep.poll() is None and time.time() < deadline and raylets:
        uid = _running_unit(raylets[0])
        if uid is not None and _trained_an_epoch(out, uid):  # a unit in the middle of training
            _kill(raylets)
            killed = time.time() - t1
        time.sleep(0.2)
    checks.append(("worker raylet killed mid-sweep", killed is not None and bool(raylets),
                   f"pids {raylets} at {killed:.0f} s" if killed is not None else "never"))
    rc = sweep.wait(timeout=1800)
    log.close()
    tail = (work / "sweep-two-node.log").read_text()[-600:].replace("\n", " | ")
    checks.append(("two-node sweep completes", rc == 0, f"exit {rc}, {time.time() - t1:.0f} s; {tail[-240:]}"))
    # 4. the same results as on one node
    runs = sorted(out.glob("runs/*/*/seed-*"))
    ref_runs = sorted((work / "one-node").glob("runs/*/*/seed-*"))
    diffs = {r.name: _same(r, q) for r, q in zip(runs, ref_runs, strict=False)}
    checks.append(("every unit's run folder", len(runs) == len(ref_runs) == 4, f"{len(runs)} vs {len(ref_runs)}"))
    checks.append(("results identical to the one-node sweep", all(not d for d in diffs.values()) and bool(diffs),
                   json.dumps(diffs)))
    hosts = [json.loads(p.read_text()).get("attempts") for p in out.glob("runs/*/units/seeds-*.json")]
    checks.append(("a unit was retried after the node died", any((a or 0) > 1 for a in hosts),
                   f"attempts per unit {hosts}"))


if __name__ == "__main__":
    sys.exit(main())
