"""Running jobs on Ray: the job interface, the task body (shared or gathered storage), the progress board, the driver.

:func:`run_jobs` runs any :class:`Job` -- a sweep's train-then-evaluate :class:`UnitSpec`, its PI
:class:`BaselineSpec`, a robustness suite's (point, controller)
(:class:`exotherm.experiments.robustness.PointJob`) -- with the same retries, resume, gathering and
progress; :func:`run_grid` is the sweep on top of it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import socket
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from tqdm.auto import tqdm

from exotherm.experiments.sweep.plan import baseline_jobs, load_spec, plan_units, write_manifest
from exotherm.experiments.sweep.spec import STORAGE, TOKEN_FILE, SweepSpec
from exotherm.experiments.sweep.unit import UnitSpec
from exotherm.experiments.sweep.views import VIEWS_DIR, write_views
from exotherm.rundir import atomic

SCRATCH_ENV = "EXOTHERM_SWEEP_SCRATCH"


class Job(Protocol):
    """One Ray task of :func:`run_jobs`: picklable (it travels to a worker), idempotent (a retry redoes it).

    ``num_gpus`` is a number or ``"auto"`` (1 where the cluster has GPUs); ``dataclasses.replace`` must
    accept it.  ``run`` writes the job's files under ``work`` (the output root, or a node-local scratch
    folder whose ``files`` the driver writes under the output root) and may send progress events
    (``{"kind": "start", "host": .., "attempt": n}``, ``{"kind": "epoch", "epoch": n}``) to ``report``.
    """

    uid: str
    num_cpus: float
    num_gpus: float | str
    compile_cache: bool

    def label(self) -> str: ...

    def finished(self, root: str | os.PathLike) -> bool: ...

    def run(self, work: Path, report: Callable[[dict], None] | None = None) -> None: ...

    def files(self, work: Path) -> dict[str, bytes]: ...

    def done_text(self, root: str | os.PathLike) -> str: ...

    # optional: ``inputs`` (folders below the output root the job reads; FolderJob's default: none)


def input_files(jobs: Sequence[Job], out_root: str | os.PathLike) -> dict[str, bytes]:
    """The files of every job's ``inputs`` folders under ``out_root`` as ``{relative path: bytes}`` (what
    a gathered worker needs before it runs); ValueError naming a folder that is not there."""
    root = Path(out_root)
    out: dict[str, bytes] = {}
    for folder in sorted({f for j in jobs for f in getattr(j, "inputs", ())}):
        if not (root / folder).is_dir():
            raise ValueError(f"a job reads {root / folder}, which does not exist")
        for p in sorted((root / folder).rglob("*")):
            if p.is_file() and not p.name.endswith(".tmp"):
                out[p.relative_to(root).as_posix()] = p.read_bytes()
    return out


def _unit_files(spec: UnitSpec, work_root: Path) -> dict[str, bytes]:
    """The unit's files under ``work_root`` (its run folders and records) as ``{relative path: bytes}``."""
    return spec.files(work_root)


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


def _job_task(job: Job, out_root: str, storage: str, token: str, driver_host: str,
              board: Any = None, inputs: Mapping[str, bytes] | None = None) -> dict[str, Any]:
    """The body of a job's Ray task: decide the storage, run the job, gather its files if needed.

    ``inputs`` (:func:`input_files`): written below a gathered job's scratch folder before it runs
    (those of the job's own ``inputs`` folders; a shared job reads them in place)."""
    shared = storage == "shared"
    if storage == "auto":
        try:
            shared = (Path(out_root) / TOKEN_FILE).read_text(encoding="utf-8").strip() == token
        except OSError:
            shared = False
    work = Path(out_root) if shared else scratch_root(out_root, driver_host)
    mine = tuple(f"{f.rstrip('/')}/" for f in getattr(job, "inputs", ()))
    if not shared and inputs and mine:
        write_unit_files({k: v for k, v in inputs.items() if k.startswith(mine)}, work)
    if job.compile_cache:
        _use_compile_cache()

    def report(ev: dict) -> None:
        if board is not None:
            board.put.remote({"unit": job.uid, **ev})

    job.run(work, report)
    files = None if shared else job.files(work)
    return {"unit": job.uid, "host": socket.gethostname(), "shared": shared, "files": files}


_unit_task = _job_task  # its name before robustness jobs ran on it too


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
class JobsResult:
    """What :func:`run_jobs` did: the jobs skipped (finished before), completed and failed (uid -> error)."""

    out_root: Path
    skipped: list[str] = dataclasses.field(default_factory=list)  # finished before this call
    completed: list[str] = dataclasses.field(default_factory=list)  # run to the end in this call
    failed: dict[str, str] = dataclasses.field(default_factory=dict)  # job -> error
    attempts: dict[str, int] = dataclasses.field(default_factory=dict)
    wall_s: float = 0.0
    workers: float = 0.0  # CPUs of the Ray cluster

    @property
    def submitted(self) -> int:
        return len(self.completed) + len(self.failed)


@dataclass
class SweepResult(JobsResult):
    units: list[UnitSpec] = dataclasses.field(default_factory=list)
    baselines: list[str] = dataclasses.field(default_factory=list)  # the PI-baseline jobs

    def summary(self) -> str:
        lines = [f"sweep: {len(self.units)} unit(s) + {len(self.baselines)} PI baseline(s) under {self.out_root}: "
                 f"{len(self.completed)} run, "
                 f"{len(self.skipped)} skipped (finished before), {len(self.failed)} failed, "
                 f"in {self.wall_s:.1f} s"]
        for uid, err in self.failed.items():
            lines.append(f"  FAILED {uid}: {err}")
        return "\n".join(lines)


def task_options(job: Job, cluster_gpus: float, max_retries: int,
                 niceness: int | None = None) -> dict[str, Any]:
    """The Ray options of a job: CPUs, GPUs (only where the cluster has GPUs), retries, its env.

    ``num_gpus: auto`` becomes 1 GPU on a cluster that reports GPUs and 0 elsewhere; the
    PI baseline (``num_gpus = 0``) never takes one.  Env vars go through the task's ``runtime_env`` (Ray merges
    them with the job's and keeps a separate worker process per env), so a CPU-only job on a
    GPU cluster gets ``JAX_PLATFORMS=cpu`` and a GPU unit ``XLA_PYTHON_CLIENT_PREALLOCATE=false``
    (units with a fractional ``num_gpus`` share a device).
    """
    gpus = 0.0
    if cluster_gpus > 0:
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
            raise ValueError("num_cpus sizes a local Ray instance; it cannot be given with address (a running cluster)")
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


def _prepare(storage: str, out_root: str | os.PathLike, uids: Sequence[str], duplicate: Callable[[str], str]) -> Path:
    """Check ``storage`` and that the uids are distinct (``duplicate(uid)`` is the error); the resolved,
    created ``out_root``."""
    if storage not in STORAGE:
        raise ValueError(f"storage must be one of {', '.join(STORAGE)}, got {storage!r}")
    seen: set[str] = set()
    for uid in uids:
        if uid in seen:
            raise ValueError(duplicate(uid))
        seen.add(uid)
    out = Path(out_root).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    return out


def run_grid(units: Sequence[UnitSpec], out_root: str | os.PathLike, address: str | None = None,
             num_cpus: int | None = None, storage: str = "auto", max_retries: int = 3, progress: bool = True,
             spec: SweepSpec | None = None, echo: Callable[[str], None] | None = None,
             baseline: bool = True, niceness: int | None = None) -> SweepResult:
    """Run ``units`` as Ray tasks (:func:`run_jobs`); results under ``out_root``.  Finished units are skipped.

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
    t_start = time.time()
    units = list(units)
    out_root = _prepare(storage, out_root, [u.uid for u in units],
                        lambda uid: "run_grid: two units have the same config hash and seeds")
    write_manifest(units, out_root, spec)
    baselines = baseline_jobs(units) if baseline else []
    ran = run_jobs([*units, *baselines], out_root, address=address, num_cpus=num_cpus, storage=storage,
                   max_retries=max_retries, progress=progress, echo=echo, niceness=niceness, desc="sweep")
    result = SweepResult(**{f.name: getattr(ran, f.name) for f in dataclasses.fields(JobsResult)},
                         units=units, baselines=[b.uid for b in baselines])

    say = echo or (tqdm.write if progress else (lambda s: None))
    views = write_views(units, baselines, out_root)
    if views and ran.submitted:
        say(f"sweep: one folder per grid point for exotherm report: {out_root / VIEWS_DIR}/"
            f"{{{','.join(v.name for v in views)}}}")
    result.wall_s = time.time() - t_start
    return result


def run_jobs(jobs: Sequence[Job], out_root: str | os.PathLike, address: str | None = None,
             num_cpus: int | None = None, storage: str = "auto", max_retries: int = 3, progress: bool = True,
             echo: Callable[[str], None] | None = None, niceness: int | None = None,
             desc: str = "sweep") -> JobsResult:
    """Run ``jobs`` as Ray tasks, results under ``out_root``; a job already ``finished`` there is skipped.

    Ray: as :func:`run_grid` says (``address``, ``num_cpus``, ``niceness``).  A job whose worker dies is
    retried ``max_retries`` times; a job that raises fails (its one-line error is in ``failed`` and
    printed) and the others go on.  ``storage``: ``shared``, ``gather`` or ``auto`` (docs/scaling.md).
    ``desc`` names the progress bar and the status lines.
    """
    t_start = time.time()
    jobs = list(jobs)
    out_root = _prepare(storage, out_root, [j.uid for j in jobs],
                        lambda uid: f"run_jobs: two jobs have the same uid {uid!r}")
    result = JobsResult(out_root=out_root)

    say = echo or (tqdm.write if progress else (lambda s: None))
    todo = []
    for u in jobs:
        if u.finished(out_root):
            result.skipped.append(u.uid)
        else:
            todo.append(u)
    if result.skipped:
        say(f"{desc}: {len(result.skipped)} of {len(jobs)} job(s) finished before: skipped")
    if not todo:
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
        files = input_files(todo, out_root)
        inputs = ray.put(files) if files else None  # once for every job; Ray hands each task the value
        task = ray.remote(_job_task)
        say(f"{desc}: {len(todo)} job(s) to run on Ray ({result.workers:g} CPUs, {cluster_gpus:g} GPUs), "
            f"storage {storage}, out {out_root}")
        pending: dict[Any, Job] = {}
        for u in todo:
            if u.num_cpus > result.workers:
                raise ValueError(f"a job requests {u.num_cpus:g} CPUs; the Ray cluster has {result.workers:g}")
            opts = task_options(u, cluster_gpus, max_retries, niceness)
            u_run = dataclasses.replace(u, num_gpus=opts["num_gpus"])
            ref = task.options(**opts).remote(u_run, str(out_root), storage, token, driver_host, board, inputs)
            pending[ref] = u
        by_id = {u.uid: u for u in todo}
        epochs: dict[str, int] = {}
        starts: dict[str, float] = {}
        shown = [""]
        bar = tqdm(total=len(jobs), initial=len(result.skipped), unit="job", desc=desc, dynamic_ncols=True,
                   disable=not progress)

        board_lost = [False]

        def show_events() -> None:
            if board_lost[0]:
                return
            try:
                events = ray.get(board.take.remote(), timeout=30)
            except ray.exceptions.RayError as e:  # its node died and it could not come back: progress only
                board_lost[0] = True
                say(f"  (progress events lost: {type(e).__name__}; the jobs go on, their results still come back)")
                return
            for ev in events:
                uid = ev.get("unit")
                if ev.get("kind") == "start":
                    attempt = int(ev.get("attempt", 1))
                    if uid in starts:  # a second start in this run: Ray retried the task
                        again = f" (attempt {attempt}: retried after its worker died, resuming from its checkpoint)"
                    elif attempt > 1:
                        again = f" (attempt {attempt}: resuming an earlier run's job)"
                    else:
                        again = ""
                    starts[uid] = time.time()
                    result.attempts[uid] = attempt
                    say(f"  started  {by_id[uid].label()} on {ev.get('host')}{again}")
                elif ev.get("kind") == "epoch":
                    epochs[uid] = int(ev.get("epoch", 0))
            running = [f"{getattr(by_id[k], 'name', k)}:{v}/{getattr(by_id[k], 'epochs', '?')}"
                       for k, v in epochs.items() if k in by_id and k not in result.completed
                       and k not in result.failed]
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
                            f"{'' if out.get('shared') else ' (gathered)'}{u.done_text(out_root)}")
                    bar.update(1)
            show_events()
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            say(f"{desc} interrupted: run the same command again to resume (finished jobs are skipped)")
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


def _final_text(u: Job, root: Path) -> str:
    return u.done_text(root)


def sweep(spec_source: str | os.PathLike | Mapping[str, Any], out: str | os.PathLike = "runs/sweep",
          address: str | None = None, num_cpus: int | None = None, progress: bool = True) -> SweepResult:
    """Validate the spec, plan the units and run them (``exotherm sweep``)."""
    spec = load_spec(spec_source)
    units = plan_units(spec)
    return run_grid(units, out, address=address, num_cpus=num_cpus, storage=spec.storage,
                    max_retries=spec.max_retries, progress=progress, spec=spec, niceness=spec.niceness)
