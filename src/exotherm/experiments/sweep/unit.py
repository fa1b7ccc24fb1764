"""The jobs of a sweep's plan (:class:`UnitSpec`, :class:`BaselineSpec`) and how a worker runs them: train (or
resume) a unit's seeds, then evaluate them; the PI baseline; whether a job is done.

The one place where train-then-evaluate lives for a sweep (local or on Ray)."""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exotherm.evaluation import scenarios
from exotherm.model.params import CSTRParams
from exotherm.rundir import atomic, layout
from exotherm.task.config import TaskConfig

RUNS_DIR = layout.RUNS_DIR
UNITS_DIR = layout.UNITS_DIR


class FolderJob:
    """A unit of a sweep's plan with its own config folder below the output root's ``runs/``.

    A subclass names the folder (``name``); ``uid`` (the key of the unit's record in the
    manifest) is that name unless the subclass refines it.
    """

    name: str

    @property
    def dirname(self) -> str:
        """The config folder relative to the output root: ``runs/<name>``."""
        return f"{RUNS_DIR}/{self.name}"

    @property
    def uid(self) -> str:
        return self.name

    @property
    def inputs(self) -> tuple[str, ...]:
        """The folders below the output root that the job reads (relative paths; none by default): a
        gathered job's worker gets their files from the driver before it runs."""
        return ()

    def done_text(self, root: str | os.PathLike) -> str:
        """What the driver's "finished" line adds (the unit's final returns): empty by default."""
        return ""


@dataclass(frozen=True)
class UnitSpec(FolderJob):
    """One unit of work: one algorithm and config, a chunk of seeds, then its evaluation.

    ``overrides`` (dotted key -> value, ``train_cfgs.total_steps`` included) reproduce the
    config with :func:`exotherm.experiments.train.train`; ``labels`` are the grid values of
    this unit (for display and reports).  Picklable: it travels to the Ray workers.
    """

    algo: str
    seeds: tuple[int, ...]
    overrides: Mapping[str, Any]
    config_hash: str
    labels: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    epochs: int = 0
    evaluate: Mapping[str, Any] | None = None
    num_cpus: float = 1.0
    num_gpus: float | str = "auto"
    compile_cache: bool = True
    variants: tuple[str, ...] = ()  # the grid points (variant_name) this config stands for
    env: Mapping[str, Any] | None = None  # {"task": TaskConfig fields, "model": CSTRParams fields}

    @property
    def name(self) -> str:
        """The unit's config folder: ``<algo>-<hash>``."""
        return f"{self.algo}-{self.config_hash}"

    @property
    def chunk(self) -> str:
        return "seeds-" + "_".join(str(s) for s in self.seeds)

    @property
    def uid(self) -> str:
        return f"{self.name}/{self.chunk}"

    @property
    def inputs(self) -> tuple[str, ...]:
        """A relative ``algo_cfgs.oracle`` (DAgger's expert, a folder below the output root), else none."""
        folder = self.overrides.get("algo_cfgs.oracle")
        return (str(folder),) if isinstance(folder, str) and not Path(folder).is_absolute() else ()

    def label(self) -> str:
        lab = " ".join(f"{k}={v}" for k, v in self.labels.items())
        return f"{self.uid}" + (f" [{lab}]" if lab else "")

    def run_dirs(self, root: str | os.PathLike) -> list[Path]:
        return [layout.run_path(Path(root) / self.dirname, self.algo, s) for s in self.seeds]

    def record_path(self, root: str | os.PathLike) -> Path:
        return Path(root) / self.dirname / UNITS_DIR / f"{self.chunk}.json"

    # the job interface of the Ray runner (exotherm.experiments.sweep.ray_driver.run_jobs)

    def finished(self, root: str | os.PathLike) -> bool:
        return unit_finished(self, root)

    def run(self, work: Path, report: Any = None) -> None:
        """Train and evaluate under ``work`` (:func:`~exotherm.experiments.sweep.unit.run_unit`)."""
        run_unit(self, work, report=report)

    def files(self, work: Path) -> dict[str, bytes]:
        """The unit's files under ``work`` (its run folders and records) as ``{relative path: bytes}``."""
        out: dict[str, bytes] = {}
        for base in self.run_dirs(work):
            for p in sorted(base.rglob("*")):
                if p.is_file() and not p.name.endswith(".tmp"):
                    out[p.relative_to(work).as_posix()] = p.read_bytes()
        units = work / self.dirname / UNITS_DIR
        if units.is_dir():
            for p in sorted(units.glob(f"{self.chunk}*")):
                if p.is_file():
                    out[p.relative_to(work).as_posix()] = p.read_bytes()
        return out

    def done_text(self, root: str | os.PathLike) -> str:
        """``: EpRet .., EpCost ..`` of the unit's record (the mean over its seeds), or empty."""
        try:
            rec = json.loads(self.record_path(root).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return ""
        vals = [v for v in rec.get("final", {}).values() if v]
        if not vals:
            return ""

        def mean(k: str) -> float:
            xs = [v[k] for v in vals if isinstance(v.get(k), (int, float))]
            return sum(xs) / len(xs) if xs else float("nan")

        return f": EpRet {mean('Metrics/EpRet'):.1f}, EpCost {mean('Metrics/EpCost'):.1f}"


@dataclass(frozen=True)
class BaselineSpec(FolderJob):
    """The PI baseline on one env variant's evaluation scenarios (one per distinct env and eval settings)."""

    env: Mapping[str, Any]
    evaluate: Mapping[str, Any]
    env_hash: str
    variants: tuple[str, ...] = ()
    num_cpus: float = 1.0
    compile_cache: bool = True
    num_gpus: float = 0.0
    epochs: int = 0
    labels: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    algo = "PI"
    seeds: tuple[int, ...] = ()

    @property
    def name(self) -> str:
        """The baseline's folder: ``PI-baseline-<env hash>``."""
        return f"{layout.BASELINE_DIR}-{self.env_hash}"

    def label(self) -> str:
        return f"{self.name} (PI baseline on {', '.join(self.variants) or 'the default env'})"

    def finished(self, root: str | os.PathLike) -> bool:
        return job_finished(self, root)

    def run(self, work: Path, report: Any = None) -> None:
        if report is not None:
            report({"kind": "start", "host": socket.gethostname(), "attempt": 1})
        run_baseline(self, work)

    def files(self, work: Path) -> dict[str, bytes]:
        folder = work / self.dirname
        return {p.relative_to(work).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def eval_kwargs(spec: UnitSpec) -> dict[str, Any]:
    """The evaluation settings of a unit (episodes, eval_seed, horizon), the protocol's defaults filled in."""
    opts = dict(spec.evaluate or {})
    return {"episodes": int(opts.get("episodes", scenarios.DEFAULT_EPISODES)),
            "eval_seed": int(opts.get("eval_seed", scenarios.DEFAULT_EVAL_SEED)),
            "horizon": int(opts.get("horizon", scenarios.DEFAULT_HORIZON))}


#: A test hook, None in production: ``before_training(spec, unit_root)`` is called in the worker
#: before a unit trains.  tests/test_sweep.py installs one in its Ray workers (a
#: ``worker_process_setup_hook``) that trains one epoch and kills the worker, to test retries.
before_training: Callable[[UnitSpec, Path], None] | None = None


def _evaluated(run: Path, kw: Mapping[str, Any]) -> bool:
    meta = layout.read_eval_meta(run)
    return meta is not None and all(meta.get(k) == kw[k] for k in ("eval_seed", "episodes", "horizon"))


def unit_finished(spec: UnitSpec, root: str | os.PathLike) -> bool:
    """Every run of the unit is trained (``done.json``) and, if asked, evaluated with the unit's settings."""
    runs = spec.run_dirs(root)
    if not all(layout.is_finished(r) for r in runs):
        return False
    if spec.evaluate is None:
        return True
    kw = eval_kwargs(spec)
    return all(_evaluated(r, kw) for r in runs)


def _count_rows(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return max(sum(1 for _ in f) - 1, 0)
    except OSError:
        return 0


class _EpochWatcher(threading.Thread):
    """Reports the unit's epochs (rows of its progress.csv files) to the driver every few seconds."""

    def __init__(self, runs: list[Path], report: Callable[[dict], None], every_s: float = 2.0):
        super().__init__(daemon=True)
        self.runs, self.report, self.every_s = runs, report, every_s
        self.stop = threading.Event()

    def run(self) -> None:
        last = -1
        while not self.stop.wait(self.every_s):
            n = min(_count_rows(r / layout.PROGRESS_FILE) for r in self.runs)
            if n != last:
                last = n
                try:
                    self.report({"kind": "epoch", "epoch": n})
                except Exception:  # the driver may be gone; training goes on
                    return


def train_unit(spec: UnitSpec, out_root: str | os.PathLike, progress: bool = False) -> list[Path]:
    """Train (or resume) the unit's seeds in one job: :func:`exotherm.experiments.train.train`.

    A relative ``algo_cfgs.oracle`` (DAgger's expert) is a folder below ``out_root``.
    """
    from exotherm.experiments.train import train

    return train(spec.algo, seeds=list(spec.seeds), out=Path(out_root) / spec.dirname,
                 overrides=dict(spec.overrides), progress=progress, relative_to=out_root)


def evaluate_unit(spec: UnitSpec, out_root: str | os.PathLike, progress: bool = False) -> Any:
    """Evaluate the unit's runs with its settings (no PI baseline: that is a job of its own)."""
    from exotherm.experiments.evaluate import evaluate_runs

    return evaluate_runs(spec.run_dirs(out_root), out=Path(out_root) / spec.dirname, baseline=False,
                         progress=progress, **eval_kwargs(spec))


def run_unit(spec: UnitSpec, out_root: str | os.PathLike,
             report: Callable[[dict], None] | None = None) -> Path:
    """Train (or resume) one unit under ``out_root`` and evaluate it; return ``<out_root>/runs/<algo>-<hash>``.

    Nothing finished is recomputed: :func:`~exotherm.experiments.train.train` skips finished
    seeds and resumes the others from their checkpoints; evaluation skips runs already
    evaluated with the same settings.  :data:`before_training` (a test hook) runs first.
    """
    root = Path(out_root)
    unit_root = root / spec.dirname
    record = spec.record_path(root)
    attempts_file = record.with_suffix(".attempts")
    attempts = _count_rows(attempts_file) + 1 if attempts_file.exists() else 1
    host = socket.gethostname()
    lines = attempts_file.read_text(encoding="utf-8") if attempts_file.exists() else "time,host,pid\n"
    atomic.atomic_write_text(attempts_file, lines + f"{time.time():.3f},{host},{os.getpid()}\n")
    if report is not None:
        report({"kind": "start", "host": host, "attempt": attempts})
    t0, cpu0 = time.time(), time.process_time()
    runs = spec.run_dirs(root)
    watcher = _EpochWatcher(runs, report) if report is not None else None
    if watcher is not None:
        watcher.start()
    try:
        if before_training is not None:
            before_training(spec, unit_root)
        train_unit(spec, root)
        t_train = time.time() - t0
        evaluated = False
        if spec.evaluate is not None:
            evaluate_unit(spec, root)
            evaluated = True
    finally:
        if watcher is not None:
            watcher.stop.set()
    final = {}
    for r in runs:
        try:
            final[r.name] = layout.read_done(r).get("final", {})
        except (OSError, json.JSONDecodeError):
            final[r.name] = {}
    atomic.atomic_write_json(record, {
        "unit": spec.uid, "algo": spec.algo, "seeds": list(spec.seeds), "config_hash": spec.config_hash,
        "labels": dict(spec.labels), "host": host, "pid": os.getpid(), "attempts": attempts,
        "train_wall_s": t_train, "wall_s": time.time() - t0, "cpu_s": time.process_time() - cpu0,
        "evaluated": evaluated,
        "evaluate": eval_kwargs(spec) if evaluated else None, "final": final, "finished_at": time.time(),
    })
    return unit_root


def run_baseline(spec: BaselineSpec, out_root: str | os.PathLike) -> Path:
    """Evaluate the PI baseline as :func:`~exotherm.experiments.evaluate.evaluate_runs` does; return its folder."""
    from exotherm.experiments.evaluate import evaluate_baseline

    folder = Path(out_root) / spec.dirname
    kw = dict(spec.evaluate)
    evaluate_baseline(folder, CSTRParams(**spec.env["model"]), TaskConfig(**spec.env["task"]), kw["episodes"],
                      kw["eval_seed"], kw["horizon"], {"variants": list(spec.variants)})
    return folder


def job_finished(job: UnitSpec | BaselineSpec, root: str | os.PathLike) -> bool:
    if isinstance(job, BaselineSpec):
        return _evaluated(Path(root) / job.dirname, job.evaluate)
    return unit_finished(job, root)
