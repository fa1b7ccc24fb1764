"""Which scenarios of the protocol can be saved, and the avoidable violations that follow (issue 12).

:func:`scenario_margins` asks the DP whether ANY controller (told the true state and the disturbance
step) keeps T <= T_hard over a scenario's episode; :func:`avoidable_columns` turns that into the
per-episode "avoidable violations".  See docs/control.md ("Evaluation behind the filter").
"""

from __future__ import annotations

import numpy as np

from exotherm.evaluation.scenarios import Scenarios, eval_task
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution, bilinear
from exotherm.oracle.robust_set import eval_tables
from exotherm.oracle.tables import Tables
from exotherm.oracle.viability import known_jump_viability
from exotherm.task.config import TaskConfig


def scenario_margins(scen: Scenarios, model: CSTRParams, task: TaskConfig,
                     resolution: Resolution = DEFAULT_RESOLUTION) -> np.ndarray:
    """Per scenario (n,) the largest margin T_hard - max T [K] any controller can keep over the episode,
    knowing the true state and the scenario's disturbance step (DP on ``resolution``; >= 0: saveable)."""
    task = eval_task(task, scen.horizon)
    return tables_margins(eval_tables(model, task, resolution), scen)


def tables_margins(tables: Tables, scen: Scenarios) -> np.ndarray:
    """:func:`scenario_margins` on eval-mode ``tables`` already built (their task's horizon and jump) [K]."""
    ks = np.unique(scen.disturbance_step)
    W = known_jump_viability(tables, ks.tolist())
    idx, w, _ = bilinear(tables.grid, np.asarray(scen.ca0, np.float64), np.asarray(scen.T0, np.float64))
    row = np.searchsorted(ks, scen.disturbance_step)
    return (W[row[:, None], idx] * w).sum(-1)


def avoidable_columns(hard_violations: np.ndarray, margins: np.ndarray) -> dict[str, np.ndarray]:
    """Episode columns: ``viability_margin`` [K], ``saveable`` (margin >= 0) and
    ``avoidable_hard_violations`` (the episode's steps above T_hard if it was saveable, else 0)."""
    m = np.asarray(margins, np.float64)
    ok = m >= 0
    return {"viability_margin": m, "saveable": ok,
            "avoidable_hard_violations": np.where(ok, np.asarray(hard_violations, np.int64), 0).astype(np.int64)}
