"""Evaluation results on disk: ``<folder>/eval/{episodes,trajectories}.parquet`` and ``meta.json``."""

from __future__ import annotations

import dataclasses
import io
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from exotherm.evaluation.protocol import episodes_frame, trajectories_frame
from exotherm.evaluation.scenarios import Scenarios
from exotherm.model.params import CSTRParams
from exotherm.rundir import layout
from exotherm.rundir.atomic import atomic_write_bytes
from exotherm.rundir.versions import eval_versions
from exotherm.task.config import TaskConfig


def parquet_bytes(df: pd.DataFrame) -> bytes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(df, preserve_index=False), buf, compression="zstd")
    return buf.getvalue()


def task_dict(task: TaskConfig) -> dict:
    """The task's fields as JSON-able data (pairs as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(task).items()}


def write_eval(folder: Path, rows: dict[str, np.ndarray], scen: Scenarios, task: TaskConfig, model: CSTRParams,
               algo: str, seed: int, meta_extra: dict, columns: Callable[[pd.DataFrame], dict] | None = None
               ) -> pd.DataFrame:
    """Write ``<folder>/eval/{episodes,trajectories}.parquet`` and ``meta.json``; return the episodes.

    ``columns(episodes) -> {name: array}``: extra per-episode columns (e.g. the avoidable violations)."""
    out = Path(folder) / layout.EVAL_DIR
    eps = episodes_frame(rows, scen, task, algo, seed, Path(folder).name)
    if columns is not None:
        for k, v in columns(eps).items():
            eps[k] = v
    atomic_write_bytes(out / layout.EPISODES_FILE, parquet_bytes(eps))
    atomic_write_bytes(out / layout.TRAJECTORIES_FILE, parquet_bytes(trajectories_frame(rows, scen, task)))
    meta = {"algo": algo, "seed": int(seed), "eval_seed": scen.eval_seed, "episodes": scen.n_episodes,
            "horizon": scen.horizon, "deterministic": True, "task": task_dict(task),
            "model": dataclasses.asdict(model), "versions": eval_versions(), **meta_extra}
    atomic_write_bytes(out / layout.EVAL_META_FILE, (json.dumps(meta, indent=2) + "\n").encode())
    return eps


def read_episodes(folder: str | Path) -> pd.DataFrame:
    return pd.read_parquet(Path(folder) / layout.EVAL_DIR / layout.EPISODES_FILE)


def read_trajectories(folder: str | Path) -> pd.DataFrame:
    return pd.read_parquet(Path(folder) / layout.EVAL_DIR / layout.TRAJECTORIES_FILE)
