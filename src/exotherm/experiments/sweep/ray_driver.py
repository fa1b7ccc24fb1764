"""Running the units on Ray: the task body (shared or gathered storage), the progress board, the driver."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exotherm.experiments.sweep.plan import baseline_jobs, plan_units, write_manifest
from exotherm.experiments.sweep.spec import STORAGE, TOKEN_FILE, UNITS_DIR, BaselineSpec, SweepSpec, UnitSpec, load_spec
from exotherm.experiments.sweep.unit import job_finished, run_baseline, run_unit
from exotherm.experiments.sweep.views import VIEWS_DIR, write_views
from exotherm.rundir import atomic

SCRATCH_ENV = "EXOTHERM_SWEEP_SCRATCH"


def _unit_files(spec: UnitSpec, work_root: Path) -> dict[str, bytes]:
    """The unit's files under ``work_root`` (its run folders and records) as ``{relative path: bytes}``."""
    out: dict[str, bytes] = {}
    unit_root = work_root / spec.dirname
    bases = [*spec.run_dirs(work_root)]
    for base in bases:
        for p in sorted(base.rglob("*")):
            if p.is_file() and not p.name.endswith(".tmp"):
                out[p.relative_to(work_root).as_posix()] = p.read_bytes()
    units = unit_root / UNITS_DIR
    if units.is_dir():
        for p in sorted(units.glob(f"{spec.chunk}*")):
            if p.is_file():
                out[p.relative_to(work_root).as_posix()] = p.read_bytes()
    return out


def write_unit_files(files: Mapping[str, bytes], out_root: str | os.PathLike) -> int:
    """Write gathered files under ``out_root`` (atomically); refuse paths that leave it."""
    root = Path(out_root).resolve()
    for rel, data in files.items():
        dest = (root / rel).resolve()
        if root != dest and root not in dest.parents:
            raise ValueError(f"gathered file {rel!r} is outside the output root")
        atomic.atomic_write_bytes(dest, data)
    return len(files)


def _node_tmp() -> Path:
    return Path(os.environ.get(SCRATCH_ENV) or Path(tempfile.gettempdir()) / "exotherm-sweep")


def scratch_root(out_root: str | os.PathLike, driver_host: str) -> Path:
    """A node-local folder for a gathered sweep (stable across retries and restarts of the same sweep).

    Under ``$EXOTHERM_SWEEP_SCRATCH`` (default ``<tmp>/exotherm-sweep``); it is not removed
    after the files went back to the driver, so a node keeps its units' checkpoints.
    """
    key = hashlib.sha256(f"{driver_host}:{Path(out_root)}".encode()).hexdigest()[:16]
    return _node_tmp() / "work" / key


def _use_compile_cache() -> None:
    """JAX's persistent compilation cache on the node (``$JAX_COMPILATION_CACHE_DIR`` if set).

    Units of one config (seed chunks, retries, a resumed sweep) then compile once per node:
    a tiny unit's 30 s of compilation becomes ~5 s.  The cache only stores compiled code
    keyed by the program, so results are unchanged.
    """
    import jax

    path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(_node_tmp() / "jax-cache")
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", path)


def _unit_task(spec: UnitSpec, out_root: str, storage: str, token: str, driver_host: str,
               board: Any = None) -> dict[str, Any]:
    """The body of a unit's Ray task: decide the storage, run the unit, gather its files if needed."""
    shared = storage == "shared"
    if storage == "auto":
        try:
            shared = (Path(out_root) / TOKEN_FILE).read_text(encoding="utf-8").strip() == token
        except OSError:
            shared = False
    work = Path(out_root) if shared else scratch_root(out_root, driver_host)
    if spec.compile_cache:
        _use_compile_cache()

    def report(ev: dict) -> None:
        if board is not None:
            board.put.remote({"unit": spec.uid, **ev})

    if isinstance(spec, BaselineSpec):
        if report is not None:
            report({"kind": "start", "host": socket.gethostname(), "attempt": 1})
        folder = run_baseline(spec, work)
        files = None if shared else {p.relative_to(work).as_posix(): p.read_bytes()
                                     for p in sorted(folder.rglob("*")) if p.is_file()}
        return {"unit": spec.uid, "host": socket.gethostname(), "shared": shared, "files": files}
    run_unit(spec, work, report=report)
    files = None if shared else _unit_files(spec, work)
    return {"unit": spec.uid, "host": socket.gethostname(), "shared": shared, "files": files}


class _Board:
    """A Ray actor collecting the workers' progress events for the driver."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def put(self, ev: dict) -> None:
        self.events.append(ev)

    def take(self) -> list[dict]:
        ev, self.events = self.events, []
        return ev


@dataclass
class SweepResult:
    units: list[UnitSpec]
    out_root: Path
    skipped: list[str] = dataclasses.field(default_factory=list)  # finished before this call
    completed: list[str] = dataclasses.field(default_factory=list)  # run to the end in this call
    failed: dict[str, str] = dataclasses.field(default_factory=dict)  # unit -> error
    baselines: list[str] = dataclasses.field(default_factory=list)  # the PI-baseline jobs
    attempts: dict[str, int] = dataclasses.field(default_factory=dict)
    wall_s: float = 0.0
    workers: float = 0.0  # CPUs of the Ray cluster

    @property
    def submitted(self) -> int:
        return len(self.completed) + len(self.failed)

    def summary(self) -> str:
        lines = [f"sweep: {len(self.units)} unit(s) + {len(self.baselines)} PI baseline(s) under {self.out_root}: "
                 f"{len(self.completed)} run, "
                 f"{len(self.skipped)} skipped (finished before), {len(self.failed)} failed, "
                 f"in {self.wall_s:.1f} s"]
        for uid, err in self.failed.items():
            lines.append(f"  FAILED {uid}: {err}")
        return "\n".join(lines)


def task_options(job: UnitSpec | BaselineSpec, cluster_gpus: float, max_retries: int,
                 niceness: int | None = None) -> dict[str, Any]:
    """The Ray options of a job: CPUs, GPUs (only where the cluster has GPUs), retries, its env.

    ``num_gpus: auto`` becomes 1 GPU on a cluster that reports GPUs and 0 elsewhere; the
    PI baseline never takes one.  Env vars go through the task's ``runtime_env`` (Ray merges
    them with the job's and keeps a separate worker process per env), so a CPU-only job on a
    GPU cluster gets ``JAX_PLATFORMS=cpu`` and a GPU unit ``XLA_PYTHON_CLIENT_PREALLOCATE=false``
    (units with a fractional ``num_gpus`` share a device).
    """
    gpus = 0.0
    if cluster_gpus > 0 and isinstance(job, UnitSpec):
        gpus = 1.0 if job.num_gpus == "auto" else float(job.num_gpus)
    env_vars = {}
    if niceness is not None:
        env_vars["RAY_worker_niceness"] = str(int(niceness))
    if cluster_gpus > 0 and gpus == 0:
        env_vars["JAX_PLATFORMS"] = "cpu"
    elif gpus > 0:
        env_vars["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    opts: dict[str, Any] = {"num_cpus": job.num_cpus, "num_gpus": gpus, "max_retries": int(max_retries),
                            "retry_exceptions": False, "name": job.uid}
    if env_vars:
        opts["runtime_env"] = {"env_vars": env_vars}
    return opts


def _connect(address: str | None, num_cpus: int | None, quiet: bool) -> bool:
    """Connect to Ray (a new local instance unless ``address``); True if this call started it."""
    import ray

    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": not quiet}
    if address:
        if num_cpus is not None:
            raise ValueError("--num-cpus sizes a local Ray instance; it cannot be given with --address")
        # Ray >= 2.5x clusters started with token authentication (the default of a local
        # `ray start` / ray.init) refuse a driver that does not send the token; a driver on
        # the same machine/user has it in ~/.ray/auth_token but only sends it in token mode.
        has_token = (Path.home() / ".ray" / "auth_token").exists() or bool(
            os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH"))
        if "RAY_AUTH_MODE" not in os.environ and has_token:
            os.environ["RAY_AUTH_MODE"] = "token"
            try:  # Ray reads its config when imported: refresh it (what Ray does for a new local cluster)
                from ray._raylet import Config

                Config.initialize("")
            except Exception:  # another Ray version: RAY_AUTH_MODE=token in the environment does it
                pass
        ray.init(address=address, **kw)
    else:
        ray.init(address="local", num_cpus=num_cpus, **kw)
    return True


def run_grid(units: Sequence[UnitSpec], out_root: str | os.PathLike, address: str | None = None,
             num_cpus: int | None = None, storage: str = "auto", max_retries: int = 3, progress: bool = True,
             spec: SweepSpec | None = None, echo: Callable[[str], None] | None = None,
             baseline: bool = True, niceness: int | None = None) -> SweepResult:
    """Run ``units`` as Ray tasks; results under ``out_root``.  Finished units are skipped.

    Connects to the Ray instance already initialised in this process, else to ``address``
    (``"auto"``, ``"ray://head:10001"``, ...), else starts a local one with ``num_cpus``
    CPUs (default: all).  A unit whose worker dies is retried ``max_retries`` times and
    resumes from its checkpoint; a unit that raises fails (its error is reported) and the
    others go on.  ``exotherm reproduce --ray`` calls this with its own units.

    With ``baseline``, the PI baseline is evaluated once per distinct env variant (and
    evaluation settings) of the evaluated units, as a job of its own
    (``<out>/PI-baseline-<hash>``).  At the end, when the grid has several points,
    ``<out>/variants/<point>/`` gathers each point's runs for ``exotherm report``.
    ``niceness`` sets the workers' nice level (Ray's default is 15: on a machine shared with
    other work, Ray's workers then only get the CPU time nobody else wants).
    """
    if storage not in STORAGE:
        raise ValueError(f"storage must be one of {', '.join(STORAGE)}, got {storage!r}")
    t_start = time.time()
    out_root = Path(out_root).expanduser().resolve()
    out_root.mkdir(parents=True, exist_ok=True)
    units = list(units)
    ids = [u.uid for u in units]
    if len(set(ids)) != len(ids):
        raise ValueError("run_grid: two units have the same config hash and seeds")
    result = SweepResult(units=units, out_root=out_root)
    write_manifest(units, out_root, spec)
    baselines = baseline_jobs(units) if baseline else []
    result.baselines = [b.uid for b in baselines]
    jobs: list[UnitSpec | BaselineSpec] = [*units, *baselines]

    from tqdm.auto import tqdm

    say = echo or (tqdm.write if progress else (lambda s: None))
    todo = []
    for u in jobs:
        if job_finished(u, out_root):
            result.skipped.append(u.uid)
        else:
            todo.append(u)
    if result.skipped:
        say(f"sweep: {len(result.skipped)} of {len(jobs)} job(s) finished before: skipped")
    if not todo:
        write_views(units, baselines, out_root)
        result.wall_s = time.time() - t_start
        return result

    import ray

    started = _connect(address, num_cpus, quiet=not progress)
    try:
        res = ray.cluster_resources()
        result.workers = float(res.get("CPU", 0))
        cluster_gpus = float(res.get("GPU", 0))
        token = uuid.uuid4().hex
        atomic.atomic_write_text(out_root / TOKEN_FILE, token + "\n")
        driver_host = socket.gethostname()
        board = _new_board(ray)
        task = ray.remote(_unit_task)
        say(f"sweep: {len(todo)} unit(s) to run on Ray ({result.workers:g} CPUs, {cluster_gpus:g} GPUs), "
            f"storage {storage}, out {out_root}")
        pending: dict[Any, UnitSpec | BaselineSpec] = {}
        for u in todo:
            if u.num_cpus > result.workers:
                raise ValueError(f"a unit requests {u.num_cpus:g} CPUs; the Ray cluster has {result.workers:g}")
            opts = task_options(u, cluster_gpus, max_retries, niceness)
            u_run = dataclasses.replace(u, num_gpus=opts["num_gpus"])
            ref = task.options(**opts).remote(u_run, str(out_root), storage, token, driver_host, board)
            pending[ref] = u
        by_id = {u.uid: u for u in todo}
        epochs: dict[str, int] = {}
        starts: dict[str, float] = {}
        shown = [""]
        bar = tqdm(total=len(jobs), initial=len(result.skipped), unit="unit", desc="sweep", dynamic_ncols=True,
                   disable=not progress)

        board_lost = [False]

        def show_events() -> None:
            if board_lost[0]:
                return
            try:
                events = ray.get(board.take.remote(), timeout=30)
            except ray.exceptions.RayError as e:  # its node died and it could not come back: progress only
                board_lost[0] = True
                say(f"  (progress events lost: {type(e).__name__}; the units go on, their results still come back)")
                return
            for ev in events:
                uid = ev.get("unit")
                if ev.get("kind") == "start":
                    attempt = int(ev.get("attempt", 1))
                    if uid in starts:  # a second start in this sweep: Ray retried the task
                        again = f" (attempt {attempt}: retried after its worker died, resuming from its checkpoint)"
                    elif attempt > 1:
                        again = f" (attempt {attempt}: resuming an earlier sweep's unit)"
                    else:
                        again = ""
                    starts[uid] = time.time()
                    result.attempts[uid] = attempt
                    say(f"  started  {by_id[uid].label()} on {ev.get('host')}{again}")
                elif ev.get("kind") == "epoch":
                    epochs[uid] = int(ev.get("epoch", 0))
            running = [f"{by_id[k].name}:{v}/{by_id[k].epochs}" for k, v in epochs.items() if k in by_id
                       and k not in result.completed and k not in result.failed]
            text = " ".join(running[:4]) + (" ..." if len(running) > 4 else "")
            if text != shown[0]:
                shown[0] = text
                bar.set_postfix_str(text, refresh=True)

        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                show_events()
                for ref in ready:
                    u = pending.pop(ref)
                    try:
                        out = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:
                        cause = e.cause if getattr(e, "cause", None) is not None else e
                        result.failed[u.uid] = f"{type(cause).__name__}: {cause}".splitlines()[0][:500]
                        say(f"  FAILED   {u.label()}: {result.failed[u.uid]}")
                    except ray.exceptions.RayError as e:  # the worker died more than max_retries times, ...
                        result.failed[u.uid] = f"{type(e).__name__}: {e}".splitlines()[0][:500]
                        say(f"  FAILED   {u.label()}: {result.failed[u.uid]}")
                    else:
                        if out.get("files") is not None:
                            write_unit_files(out["files"], out_root)
                        result.completed.append(u.uid)
                        dt = time.time() - starts.get(u.uid, t_start)
                        say(f"  finished {u.label()} in {dt:.1f} s on {out.get('host')}"
                            f"{'' if out.get('shared') else ' (gathered)'}{_final_text(u, out_root)}")
                    bar.update(1)
            show_events()
            views = write_views(units, baselines, out_root)
            if views:
                say(f"sweep: one folder per grid point for exotherm report: {out_root / VIEWS_DIR}/"
                    f"{{{','.join(v.name for v in views)}}}")
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            say("sweep interrupted: run the same command again to resume (finished units are skipped)")
            raise
        finally:
            bar.close()
    finally:
        if started:
            ray.shutdown()
    result.wall_s = time.time() - t_start
    return result


def _new_board(ray: Any) -> Any:
    """The progress board: on the driver's node (a worker node may die), restarted if its node dies."""
    opts: dict[str, Any] = {"num_cpus": 0, "max_restarts": -1, "max_task_retries": -1}
    try:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        opts["scheduling_strategy"] = NodeAffinitySchedulingStrategy(
            node_id=ray.get_runtime_context().get_node_id(), soft=True)
    except Exception:  # Ray Client or another Ray version: anywhere, restartable
        pass
    return ray.remote(**opts)(_Board).remote()


def _final_text(u: UnitSpec | BaselineSpec, root: Path) -> str:
    if isinstance(u, BaselineSpec):
        return ""
    try:
        rec = json.loads(u.record_path(root).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return ""
    vals = [v for v in rec.get("final", {}).values() if v]
    if not vals:
        return ""

    def mean(k: str) -> float:
        xs = [v[k] for v in vals if isinstance(v.get(k), (int, float))]
        return sum(xs) / len(xs) if xs else float("nan")

    return f": EpRet {mean('Metrics/EpRet'):.1f}, EpCost {mean('Metrics/EpCost'):.1f}"


def sweep(spec_source: str | os.PathLike | Mapping[str, Any], out: str | os.PathLike = "runs/sweep",
          address: str | None = None, num_cpus: int | None = None, progress: bool = True) -> SweepResult:
    """Validate the spec, plan the units and run them (``exotherm sweep``)."""
    spec = load_spec(spec_source)
    units = plan_units(spec)
    return run_grid(units, out, address=address, num_cpus=num_cpus, storage=spec.storage,
                    max_retries=spec.max_retries, progress=progress, spec=spec, niceness=spec.niceness)
