"""Every file name of the run-folder format, reading a run folder, progress.csv.

A *run folder* is a folder holding ``progress.csv`` (see :mod:`exotherm.rundir` for its
files); its evaluation is ``<run>/eval/``.  A sweep or reproduction folder holds run folders
below ``runs/`` next to its manifest.  These names are spelled here and nowhere else.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exotherm.model.params import CSTRParams
from exotherm.rundir.atomic import atomic_write_text
from exotherm.task.config import TaskConfig

# ----------------------------------------------------------------------------- one training run
CONFIG_FILE = "config.yaml"
META_FILE = "meta.json"
PROGRESS_FILE = "progress.csv"
POLICY_FILE = "policy.npz"
DONE_FILE = "done.json"
CHECKPOINT_DIR = "checkpoints"
TB_EVENT_FILE = Path("tb") / "events.out.tfevents.0.exotherm"
# the OmniSafe backend's extra files
OMNISAFE_DIR = "omnisafe"  # OmniSafe's own log folder inside the run folder
OMNISAFE_PROGRESS = "progress.omnisafe.csv"  # OmniSafe's progress.csv, renamed at the end
OMNISAFE_CONFIG = "omnisafe_config.json"
OMNISAFE_LOG = "omnisafe.log"  # the launcher's log of the OmniSafe process

# ----------------------------------------------------------------------------- its evaluation
EVAL_DIR = "eval"
SHIELD_DIR = "shield"  # <run>/shield/eval/: the run's policy behind the JAX shield (evaluate --shield)
EPISODES_FILE = "episodes.parquet"
TRAJECTORIES_FILE = "trajectories.parquet"
EVAL_META_FILE = "meta.json"
BASELINE_DIR = "PI-baseline"  # the PI baseline's evaluation folder beside the runs

# ----------------------------------------------------------------------------- sweep and reproduction folders
SWEEP_MANIFEST = "sweep.json"
RUNS_DIR = "runs"
UNIT_FILE = "unit.json"
UNITS_DIR = "units"
SWEEP_VIEWS_DIR = "variants"  # per grid point: hard-linked views of the runs
SWEEP_TOKEN_FILE = ".sweep-token"
REPRODUCE_FILE = "reproduce.json"
REPORT_DIR = "report"
ORACLE_DIR = "oracle"  # <runs>/oracle/{train,eval}/: the DP oracle of the study's task in each mode

# ----------------------------------------------------------------------------- robustness suite (exotherm robustness)
ROBUSTNESS_DIR = "robustness"  # default output beside the runs; the report embeds it when present
ROBUSTNESS_PLAN = "plan.json"  # the validated spec and its points (which (kind, value) is which point)
ROBUSTNESS_POINTS = "points"  # points/<point>/<controller>.parquet (episodes) and <controller>.json (meta, last)
ROBUSTNESS_SUMMARY = "robustness"  # stem of the summary table (.md, .csv, .tex)


def run_path(out: str | os.PathLike, algo: str, seed: int) -> Path:
    return Path(out) / algo / f"seed-{int(seed)}"


def is_run_dir(path: str | os.PathLike) -> bool:
    return (Path(path) / PROGRESS_FILE).exists()


def is_finished(run: str | os.PathLike) -> bool:
    """The run's training is finished (``done.json`` written)."""
    return (Path(run) / DONE_FILE).exists()


def training_finished(run: str | os.PathLike) -> bool | None:
    """Whether the run's training finished (``done.json``); None for a folder that is no engine
    run (no ``meta.json``: nothing says whether it is complete)."""
    run = Path(run)
    if (run / DONE_FILE).exists():
        return True
    return False if (run / META_FILE).exists() else None


def read_done(run: str | os.PathLike) -> dict:
    return json.loads((Path(run) / DONE_FILE).read_text(encoding="utf-8"))


def read_json(path: str | os.PathLike) -> dict:
    """A JSON file's mapping, ``{}`` when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}


def check_backend(path: str | os.PathLike, backend: str, hint: str) -> None:
    """ValueError if the run folder ``path`` holds a run of another backend (its meta.json's
    ``backend``; a run without one is the JAX engine's); ``hint`` says what to do instead."""
    meta_file = Path(path) / META_FILE
    if not meta_file.exists():
        return
    try:
        found = json.loads(meta_file.read_text(encoding="utf-8")).get("backend", "jax")
    except (OSError, ValueError) as exc:
        raise ValueError(f"run folder {path}: unreadable meta.json ({exc})") from exc
    if found != backend:
        raise ValueError(f"run folder {path} holds a run of the {found} backend; {hint}")


# ----------------------------------------------------------------------------- progress.csv


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, float) else str(v)  # repr: shortest string that reads back exactly


def write_progress(path: str | os.PathLike, columns: list[str], rows: list[dict[str, Any]]) -> None:
    """progress.csv, rewritten atomically (floats as repr, so they read back exactly)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([_fmt(row.get(c, "")) for c in columns])
    atomic_write_text(path, buf.getvalue())


def _number(column: str, v: str) -> float | None:
    return float(v) if v != "" else None


def read_progress(path: str | os.PathLike, parse: Callable[[str, str], Any] = _number
                  ) -> tuple[list[str], list[dict[str, Any]]]:
    """Columns and rows of a progress.csv (values as float; '' kept as None; ``parse(column, text)``
    converts a cell otherwise, e.g. OmniSafe's own progress.csv); ([], []) if missing or empty."""
    path = Path(path)
    if not path.exists():
        return [], []
    with open(path, newline="", encoding="utf-8") as f:
        r = csv.reader(f)
        try:
            cols = next(r)
        except StopIteration:
            return [], []
        rows = []
        for n, line in enumerate(r, start=2):
            try:
                rows.append({c: parse(c, v) for c, v in zip(cols, line, strict=False)})
            except ValueError:
                raise ValueError(f"{path} is damaged: line {n} is not numbers") from None
    return cols, rows


def count_progress_rows(path: str | os.PathLike) -> int:
    """Finished epochs recorded in a progress.csv (0 if it is missing)."""
    return len(read_progress(path)[1])


def progress_frame(path: str | os.PathLike) -> Any:
    """A progress.csv as a pandas DataFrame (the reports' view); ValueError if unreadable."""
    import pandas as pd

    try:
        return pd.read_csv(path)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise ValueError(f"cannot read {path}: {e}") from None


# ----------------------------------------------------------------------------- reading a run folder


@dataclass(frozen=True)
class RunInfo:
    """What the evaluator and the reports need of one run folder."""

    path: Path
    algo: str
    seed: int
    task: TaskConfig
    model: CSTRParams
    cost_limit: float | None
    config: dict


def find_run_dirs(paths: Iterable[str | Path]) -> list[Path]:
    """Every run folder (a folder holding ``progress.csv``) at or below each path; error if a path has none."""
    out: list[Path] = []
    seen: set[tuple[int, int]] = set()
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise ValueError(f"{p}: no such file or directory")
        if not p.is_dir():
            raise ValueError(f"{p} is not a directory")
        found = sorted({f.parent for f in p.rglob(PROGRESS_FILE) if EVAL_DIR not in f.parent.relative_to(p).parts})
        if (p / PROGRESS_FILE).exists():
            found = sorted({p, *found})
        if not found:
            raise ValueError(f"{p}: no run folders (folders with {PROGRESS_FILE}) at or below it")
        for f in found:
            st = (f / PROGRESS_FILE).stat()
            if f not in out and (st.st_dev, st.st_ino) not in seen:  # hard-linked copies (sweep views) once
                seen.add((st.st_dev, st.st_ino))
                out.append(f)
    return out


def read_config(run: str | Path) -> dict:
    """A run folder's ``config.yaml`` as a mapping (``{}`` if there is none)."""
    import yaml

    path = Path(run) / CONFIG_FILE
    if not path.exists():
        return {}
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as e:
        raise ValueError(f"{path} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a mapping")
    return data


def env_of(cfg: dict, where: str) -> tuple[TaskConfig, CSTRParams]:
    """The task and reactor of a config mapping's ``env_cfgs.{task,model}``."""
    env = cfg.get("env_cfgs") or {}
    try:
        task = TaskConfig(**(env.get("task") or {}))
        model = CSTRParams(**(env.get("model") or {}))
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: bad env_cfgs: {e}") from None
    return task, model


def read_run(run: str | Path) -> RunInfo:
    """Algorithm, seed, task, model and cost limit of a run folder (``config.yaml``, else its path)."""
    from exotherm.runconfig import cost_limit_in  # here: runconfig needs PyYAML, the light modules not

    run = Path(run)
    cfg = read_config(run)
    algo = cfg.get("algo")
    seed = cfg.get("seed")
    m = re.search(r"seed[-_]?(\d+)", run.name)
    if seed is None and m:
        seed = int(m.group(1))
    if algo is None:
        algo = run.parent.name if m else run.name
    task, model = env_of(cfg, str(run / CONFIG_FILE))
    return RunInfo(path=run, algo=str(algo), seed=int(seed if seed is not None else 0), task=task, model=model,
                   cost_limit=cost_limit_in(cfg), config=cfg)


def read_eval_meta(folder: str | Path) -> dict | None:
    """``<folder>/eval/meta.json``, or None if there is none (or it is unreadable)."""
    p = Path(folder) / EVAL_DIR / EVAL_META_FILE
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
