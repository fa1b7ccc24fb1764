"""Split keyword overrides between the model (CSTRParams) and the task (TaskConfig)."""

from __future__ import annotations

import dataclasses
from typing import Any

from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

MODEL_FIELDS = frozenset(f.name for f in dataclasses.fields(CSTRParams))
TASK_FIELDS = frozenset(f.name for f in dataclasses.fields(TaskConfig))


def build_configs(
    params: CSTRParams | None = None, task: TaskConfig | None = None, **overrides: Any
) -> tuple[CSTRParams, TaskConfig]:
    """(CSTRParams, TaskConfig) from optional bases plus field overrides of either.

    Raises ValueError naming any keyword that is a field of neither.
    """
    unknown = sorted(set(overrides) - MODEL_FIELDS - TASK_FIELDS)
    if unknown:
        raise ValueError(
            f"unknown environment option(s) {unknown}; valid model fields: {sorted(MODEL_FIELDS)}, "
            f"task fields: {sorted(TASK_FIELDS)}"
        )
    params = params if params is not None else CSTRParams()
    task = task if task is not None else TaskConfig()
    model_kw = {k: v for k, v in overrides.items() if k in MODEL_FIELDS}
    task_kw = {k: v for k, v in overrides.items() if k in TASK_FIELDS}
    if model_kw:
        params = params.replace(**model_kw)
    if task_kw:
        task = task.replace(**task_kw)
    return params, task
