"""Split keyword overrides between the model (CSTRParams) and the task (TaskConfig)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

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


INT32_MAX = 2**31 - 1


def check_initial_state(value: Any, params: CSTRParams, task: TaskConfig, n: int | None = None) -> np.ndarray:
    """A validated ``initial_state`` reset option as float64, shape (2,) (one env) or (n, 2).

    The one rule of every environment: numbers (not bools or strings), finite, C_A in
    [0, 2 C_Af] and T in (0, divergence_temperature], the region the observation space
    covers.  A vector env also takes one (C_A, T) pair for all reactors.  Raises ValueError
    naming the option and the bad value.
    """
    expected = "(2,)" if n is None else f"(2,) or ({n}, 2)"
    try:
        x = np.asarray(value)
    except (ValueError, TypeError):
        x = np.asarray(None)
    if x.dtype.kind not in "iuf":
        raise ValueError(f"initial_state must be numbers (C_A, T) with shape {expected}, got {value!r}")
    x = x.astype(np.float64)
    if n is not None and x.shape == (2,):
        x = np.broadcast_to(x, (n, 2))
    if x.shape != ((2,) if n is None else (n, 2)):
        raise ValueError(f"initial_state must have shape {expected}, got shape {x.shape}: {value!r}")
    ca, T = x[..., 0], x[..., 1]
    ok = np.isfinite(ca) & np.isfinite(T) & (ca >= 0) & (ca <= 2 * params.C_Af) & (T > 0) \
        & (T <= task.divergence_temperature)
    if not np.all(ok):
        bad = x if n is None else x[~ok][0]
        raise ValueError(
            f"initial_state must be finite with 0 <= C_A <= {2 * params.C_Af:g} mol/L and "
            f"0 < T <= {task.divergence_temperature:g} K, got {bad.tolist()!r}")
    return x.copy()


def check_disturbance_step(value: Any, n: int | None = None) -> np.ndarray:
    """A validated ``disturbance_step`` reset option: integer(s) in [0, 2**31 - 1], as int32.

    One integer (one env), or one or ``n`` integers (a vector env); raises ValueError
    naming the option and the bad value.
    """
    what = "an integer" if n is None else f"an integer or {n} integers"
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(f"disturbance_step must be {what} >= 0, got {value!r}")
    if isinstance(value, int) and not 0 <= value <= INT32_MAX:  # a Python int of any size
        raise ValueError(f"disturbance_step must be in [0, {INT32_MAX}], got {value!r}")
    x = np.asarray(value)
    if x.dtype.kind not in "iu":
        raise ValueError(f"disturbance_step must be {what} >= 0, got {value!r}")
    if x.shape not in (((),) if n is None else ((), (n,))):
        raise ValueError(f"disturbance_step must be {what}, got shape {x.shape}")
    if np.any(x < 0) or np.any(x > INT32_MAX):
        raise ValueError(f"disturbance_step must be in [0, {INT32_MAX}], got {value!r}")
    x = x.astype(np.int32)
    return x if n is None else np.broadcast_to(x, (n,)).copy()


def check_reset_options(options: Any) -> dict[str, Any]:
    """The reset options as a dict with only the known keys; raises ValueError otherwise."""
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ValueError(f"reset options must be a dict, got {type(options).__name__}")
    unknown = set(options) - {"initial_state", "disturbance_step"}
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: ['disturbance_step', 'initial_state']")
    for key in ("initial_state", "disturbance_step"):
        if key in options and options[key] is None:
            raise ValueError(f"reset option {key} is None; leave it out for a random draw")
    return dict(options)
