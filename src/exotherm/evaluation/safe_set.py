"""The predictive safety filter on the DP's robust viability set, and which scenarios can be saved (issue 12).

``exotherm.control`` (the filter) and ``exotherm.oracle`` (the DP) are siblings that may not import
each other; this module composes them:

* :func:`dp_safe_set` -- the robust viability set of ``exotherm.oracle.viability`` on the eval-mode
  tables, as the boundary arrays the filter takes: T_max(C_A) before the jump (the jump may still
  come, at any step) and after it (no jump to come), cut at T_hard; the set and the tables are
  owned (and cached) by :mod:`exotherm.oracle.robust_set`, shared with the JAX shield.
* :func:`make_safety_filter` -- a :class:`~exotherm.control.safety_filter.PredictiveSafetyFilter` on
  that set (``boundary="dp"``, the default of every filter exotherm builds) or on the sufficient
  jump-then-full-cooling set (``boundary="simulated"``).
* :func:`scenario_margins` / :func:`avoidable_columns` -- for each scenario of the protocol, whether
  ANY controller (told the true state and the disturbance step) keeps T <= T_hard over the episode,
  and the per-episode "avoidable violations" that follow from it.

See ``docs/control.md`` ("The DP's safe set").
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from exotherm.evaluation.scenarios import Scenarios, eval_task
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution, StateGrid, bilinear
from exotherm.oracle.robust_set import DEFAULT_SAFE_SET, SAFE_SETS, check_safe_set  # noqa: F401 (one owner)
from exotherm.task.config import TaskConfig

FILTER_BOUNDARIES = ("dp", "simulated")
DEFAULT_FILTER_BOUNDARY = "dp"


@dataclass(frozen=True)
class SafeSet:
    """The filter's safe set {T <= T_max(C_A)} before and after the jump, from the DP.

    ``T_max`` and ``T_max_after`` are the sub-grid zero crossings of the DP's worst-case margins
    w0 and w1 along T (the DP's own bilinear interpolation), capped at T_hard; where no grid
    state of a column is viable they are the grid's lowest T (nothing there to save).
    """

    ca: np.ndarray  # (n_ca,) [mol/L]
    T_max: np.ndarray  # (n_ca,) [K], the jump still to come (at any step)
    T_max_after: np.ndarray  # (n_ca,) [K], after the jump
    resolution: Resolution
    iterations: int  # of the viability fixed point
    converged: bool
    monotone: bool  # every grid state below T_max (and T_max_after) is viable: the set is {T <= T_max(C_A)}
    build_s: float  # wall time to get it: tables + fixed point, or the cache's copy [s]

    @property
    def boundary(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ca, self.T_max

    @property
    def post_boundary(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ca, self.T_max_after


def dp_tables(model: CSTRParams, task: TaskConfig, resolution: Resolution = DEFAULT_RESOLUTION) -> Any:
    """The eval-mode DP tables of (model, task) on ``resolution``: :func:`exotherm.oracle.robust_set.eval_tables`
    (built once per process, shared with the shield)."""
    from exotherm.oracle.robust_set import eval_tables

    return eval_tables(model, eval_task(task, task.horizon), resolution)


def crossing(w: np.ndarray, grid: StateGrid, cap: float) -> tuple[np.ndarray, bool]:
    """Per C_A column the T [K] where the bilinear interpolate of the margins ``w`` (n_x,) crosses 0
    above the highest viable grid point (capped at ``cap``), and whether every grid state below it is viable."""
    W = w.reshape(grid.shape)
    T = grid.T
    out = np.full(grid.shape[0], float(T[0]))
    monotone = True
    for i in range(grid.shape[0]):
        ok = np.flatnonzero((W[i] >= 0) & (T <= cap))
        if ok.size == 0:
            continue
        j = int(ok[-1])
        below = W[i, : j + 1] >= 0
        monotone &= bool(below.all())
        t = float(T[j])
        if j + 1 < T.size and W[i, j + 1] < 0:  # linear interpolation of the margin between j and j + 1
            t += (T[j + 1] - T[j]) * float(W[i, j]) / float(W[i, j] - W[i, j + 1])
        out[i] = min(t, cap)
    return out, monotone


def dp_safe_set(model: CSTRParams, task: TaskConfig, resolution: Resolution = DEFAULT_RESOLUTION) -> SafeSet:
    """The DP's robust viability set of (model, task) as the filter's boundaries.

    The set is :func:`exotherm.oracle.robust_set.viability` (one build per process, shared with the shield,
    and kept in the oracle's disk cache); building it (eval-mode tables on the default grid, then the fixed
    point) takes about a minute of CPU (``SafeSet.build_s``, docs/oracle.md), reading it back milliseconds.
    """
    from exotherm.oracle.grid import make_grid
    from exotherm.oracle.robust_set import viability

    if not isinstance(resolution, Resolution):
        raise ValueError(f"resolution must be an exotherm.oracle.grid.Resolution, got {resolution!r}")
    task = eval_task(task, task.horizon)
    t0 = time.perf_counter()
    v = viability(model, task, resolution)
    grid = make_grid(model, task, resolution)
    T0, m0 = crossing(v.w0, grid, task.hard_limit)
    T1, m1 = crossing(v.w1, grid, task.hard_limit)
    for a in (T0, T1):
        a.setflags(write=False)
    return SafeSet(ca=grid.ca.copy(), T_max=T0, T_max_after=T1, resolution=resolution,
                   iterations=v.iterations, converged=v.converged, monotone=m0 and m1,
                   build_s=time.perf_counter() - t0)


#: The window-aware filter's default margin [K] (the time-blind one keeps the filter's 1 K).  On S_t the
#: filter brings the reactor to the set's edge just as the window opens, and the jump sample amplifies the
#: measurement noise: with 1 K, PI+filter crossed T_hard in 2 of the protocol's 62 saveable scenarios
#: (episodes 18 and 74: the jump landed 1.2 K above the branch's prediction; docs/control.md), with 2 K in none.
WINDOWED_MARGIN = 2.0


@dataclass(frozen=True)
class WindowedSafeSet:
    """The filter's window-aware set: {T <= T_max[t](C_A)} at step t before the jump (rows t = 0..hi + 1,
    the last the no-jump set: the jump has come), {T <= T_max_after(C_A)} after it; sub-grid crossings of
    the DP's margins as :class:`SafeSet`, capped at T_hard."""

    ca: np.ndarray  # (n_ca,) [mol/L]
    T_max: np.ndarray  # (hi + 2, n_ca) [K]
    T_max_after: np.ndarray  # (n_ca,) [K]
    window: tuple[int, int]  # (lo, hi) [steps], inclusive
    resolution: Resolution
    monotone: bool
    build_s: float  # [s]

    @property
    def window_boundary(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ca, self.T_max

    @property
    def post_boundary(self) -> tuple[np.ndarray, np.ndarray]:
        return self.ca, self.T_max_after


def dp_windowed_set(model: CSTRParams, task: TaskConfig,
                    resolution: Resolution = DEFAULT_RESOLUTION) -> WindowedSafeSet:
    """The DP's window-aware set S_t of ``task``'s own disturbance window (its mode's: eval 60-80, train
    40-60) as the filter's boundaries: :func:`exotherm.oracle.robust_set.windowed` (cached in memory and on disk)."""
    from exotherm.oracle.grid import make_grid
    from exotherm.oracle.robust_set import windowed

    if not isinstance(resolution, Resolution):
        raise ValueError(f"resolution must be an exotherm.oracle.grid.Resolution, got {resolution!r}")
    t0 = time.perf_counter()
    W = windowed(model, task, resolution)
    grid = make_grid(model, eval_task(task, task.horizon), resolution)
    rows = [crossing(w, grid, task.hard_limit) for w in W.w0]
    T1, m1 = crossing(W.w1, grid, task.hard_limit)
    T0 = np.stack([r[0] for r in rows])
    for a in (T0, T1):
        a.setflags(write=False)
    return WindowedSafeSet(ca=grid.ca.copy(), T_max=T0, T_max_after=T1, window=W.window, resolution=resolution,
                           monotone=m1 and all(r[1] for r in rows), build_s=time.perf_counter() - t0)


def check_filter_boundary(boundary: Any) -> str:
    if boundary not in FILTER_BOUNDARIES:
        raise ValueError(f"filter boundary must be one of {FILTER_BOUNDARIES}, got {boundary!r}")
    return str(boundary)


def resolve_safe_set(boundary: str, safe_set: str | None) -> str:
    """The safe set of a filter on ``boundary``: ``safe_set``, or by default ``windowed`` on the DP's
    boundary and ``robust`` on the simulated one (which has no clock; asking it for ``windowed`` is an error)."""
    boundary = check_filter_boundary(boundary)
    if safe_set is None:
        return DEFAULT_SAFE_SET if boundary == "dp" else "robust"
    if check_safe_set(safe_set) == "windowed" and boundary == "simulated":
        raise ValueError("the simulated boundary is time-blind: use safe set 'robust' with it (or the 'dp' boundary)")
    return safe_set


def filter_boundaries(model: CSTRParams, task: TaskConfig, boundary: str = DEFAULT_FILTER_BOUNDARY,
                      resolution: Resolution = DEFAULT_RESOLUTION, safe_set: str | None = None) -> dict[str, Any]:
    """The set keywords of :class:`PredictiveSafetyFilter`: ``{"boundary", "post_boundary"}`` of the DP's
    time-blind set (``"dp"``, ``safe_set="robust"``) or of the jump-then-full-cooling set and its no-jump twin
    (``"simulated"``), plus ``{"window_boundary", "window"}`` of the window-aware S_t (``"dp"``, ``"windowed"``,
    the default)."""
    from exotherm.control.safety_filter import simulated_boundary

    which = resolve_safe_set(boundary, safe_set)
    if boundary == "simulated":
        return {"boundary": simulated_boundary(model, task),
                "post_boundary": simulated_boundary(model, task, magnitude=0.0)}
    s = dp_safe_set(model, task, resolution)
    out: dict[str, Any] = {"boundary": s.boundary, "post_boundary": s.post_boundary}
    if which == "windowed":
        w = dp_windowed_set(model, task, resolution)
        out.update(window_boundary=w.window_boundary, window=w.window)
    return out


def make_safety_filter(model: CSTRParams, task: TaskConfig, boundary: str = DEFAULT_FILTER_BOUNDARY,
                       resolution: Resolution = DEFAULT_RESOLUTION, safe_set: str | None = None, **kw: Any) -> Any:
    """A :class:`~exotherm.control.safety_filter.PredictiveSafetyFilter` on the DP's window-aware set (default;
    margin :data:`WINDOWED_MARGIN`), its time-blind robust set (``safe_set="robust"``) or the simulated one;
    ``kw`` go to the filter (``boundary``/``post_boundary`` arrays override, ``margin`` too)."""
    from exotherm.control.safety_filter import PredictiveSafetyFilter

    sets: dict[str, Any] = {}
    if "boundary" not in kw or "post_boundary" not in kw:
        sets = filter_boundaries(model, task, boundary, resolution, safe_set)
    if "window_boundary" in sets:
        sets["margin"] = WINDOWED_MARGIN
    return PredictiveSafetyFilter(model, task, **{**sets, **kw})


# ----------------------------------------------------------------------------- avoidable violations


def scenario_margins(scen: Scenarios, model: CSTRParams, task: TaskConfig,
                     resolution: Resolution = DEFAULT_RESOLUTION) -> np.ndarray:
    """Per scenario (n,) the largest margin T_hard - max T [K] any controller can keep over the episode,
    knowing the true state and the scenario's disturbance step (DP on ``resolution``; >= 0: saveable)."""
    from exotherm.oracle.viability import known_jump_viability

    task = eval_task(task, scen.horizon)
    tables = dp_tables(model, task, resolution)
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
