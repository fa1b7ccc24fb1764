"""The safe sets a filter or shield guards, as the filter's boundaries T_max(C_A) [K].

* :func:`dp_safe_set` -- the DP's time-blind robust viability set (the jump may come at any step) and
  its no-jump twin, from the oracle's eval-mode margins (:mod:`exotherm.oracle.robust_set`, cached);
* :func:`dp_windowed_set` -- the DP's window-aware S_t of the task's disturbance window;
* :func:`simulated_boundary` -- the sufficient jump-then-full-cooling set (no DP);
* :func:`filter_boundaries` -- the set keywords of a :class:`~exotherm.safety.filter.PredictiveSafetyFilter`.

See docs/control.md ("The robust safe set", "The clock").
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from exotherm.control.mpc import check_pos
from exotherm.model.dynamics import coolant_temperature
from exotherm.model.integrators import adaptive_sample
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution, StateGrid, make_grid
from exotherm.oracle.robust_set import eval_task, viability, windowed
from exotherm.safety import DEFAULT_SAFE_SET, check_safe_set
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
    and kept in the oracle's disk cache; its build time in ``SafeSet.build_s`` [s], docs/oracle.md).
    """
    if not isinstance(resolution, Resolution):
        raise ValueError(f"resolution must be an exotherm.oracle.grid.Resolution, got {resolution!r}")
    task = eval_task(task)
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
    if not isinstance(resolution, Resolution):
        raise ValueError(f"resolution must be an exotherm.oracle.grid.Resolution, got {resolution!r}")
    t0 = time.perf_counter()
    W = windowed(model, task, resolution)
    grid = make_grid(model, eval_task(task), resolution)
    rows = [crossing(w, grid, task.hard_limit) for w in W.w0]
    T1, m1 = crossing(W.w1, grid, task.hard_limit)
    T0 = np.stack([r[0] for r in rows])
    for a in (T0, T1):
        a.setflags(write=False)
    return WindowedSafeSet(ca=grid.ca.copy(), T_max=T0, T_max_after=T1, window=W.window, resolution=resolution,
                           monotone=m1 and all(r[1] for r in rows), build_s=time.perf_counter() - t0)


def jump_then_cool_peak(ca: np.ndarray, T: np.ndarray, params: CSTRParams, task: TaskConfig, steps: int,
                        magnitude: float | None = None) -> np.ndarray:
    """Peak T [K] over ``steps`` samples after the jump at (C_A, T) followed by full cooling (a = -1)."""
    mag = task.disturbance_magnitude if magnitude is None else magnitude
    c = np.asarray(ca, float).copy()
    t = np.asarray(T, float) + mag
    peak = t.copy()
    Tc = float(coolant_temperature(-1.0, params))
    for _ in range(steps):
        c, t, _ = adaptive_sample(c, t, np.full_like(t, Tc), task.dt, params, task.rtol, task.atol)
        t = np.where(np.isfinite(t), t, np.inf)
        peak = np.maximum(peak, t)
    return peak


@functools.lru_cache(maxsize=8)
def _simulated_boundary(params: CSTRParams, task: TaskConfig, n_grid: int, ca_max: float, steps: int,
                        T_low: float, magnitude: float) -> tuple[np.ndarray, np.ndarray]:
    ca = np.linspace(0.0, ca_max, n_grid)
    lo = np.full(n_grid, T_low)
    hi = np.full(n_grid, task.hard_limit - magnitude)  # the jump itself must stay <= T_hard
    ok_lo = jump_then_cool_peak(ca, lo, params, task, steps, magnitude) <= task.hard_limit
    for _ in range(16):  # bisection to (hi - lo) / 2^16 ~ 2e-3 K
        mid = 0.5 * (lo + hi)
        ok = jump_then_cool_peak(ca, mid, params, task, steps, magnitude) <= task.hard_limit
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    T_max = np.where(ok_lo, lo, T_low)
    T_max.setflags(write=False)
    ca.setflags(write=False)
    return ca, T_max


def simulated_boundary(params: CSTRParams | None = None, task: TaskConfig | None = None, *, n_grid: int = 41,
                       ca_max: float | None = None, steps: int = 60,
                       T_low: float = 250.0, magnitude: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(ca_grid, T_max): for each C_A the largest T from which the jump (``magnitude``, default the
    task's) followed by full cooling -- in the jump's own sample too -- keeps T <= T_hard for
    ``steps`` samples (bisection, 2e-3 K).  ``magnitude=0`` gives the nominal (no-jump) boundary
    that the filter's disturbance branch uses.

    A SUFFICIENT check of robust safety: full cooling right after the jump is one way to avoid
    T_hard, so every state below the boundary is robustly safe, but a state above it might be
    saved by a cleverer backup.  Below the boundary, safety is assumed monotone in T (checked in
    tests/test_safety_filter.py).  The DP's sets (:func:`dp_safe_set`, :func:`dp_windowed_set`) are
    the default of exotherm's filters (docs/control.md compares them).
    Where even ``T_low`` fails the boundary is ``T_low`` (nothing to save).
    """
    params = params if params is not None else CSTRParams()
    task = task if task is not None else TaskConfig()
    ca_max = 1.2 * params.C_Af if ca_max is None else check_pos("ca_max", ca_max)
    if isinstance(n_grid, bool) or not isinstance(n_grid, int) or n_grid < 2:
        raise ValueError(f"n_grid must be an integer >= 2, got {n_grid!r}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    mag = task.disturbance_magnitude if magnitude is None else check_pos("magnitude", magnitude, allow_zero=True)
    return _simulated_boundary(params, task, n_grid, float(ca_max), steps, float(T_low), float(mag))


def check_filter_boundary(boundary: Any) -> str:
    """``boundary`` if it is one of :data:`FILTER_BOUNDARIES` (a one-line ValueError otherwise)."""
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
    """The set keywords of :class:`~exotherm.safety.filter.PredictiveSafetyFilter`: ``{"boundary",
    "post_boundary"}`` of the DP's time-blind set (``"dp"``, ``safe_set="robust"``) or of the
    jump-then-full-cooling set and its no-jump twin (``"simulated"``), plus ``{"window_boundary",
    "window"}`` of the window-aware S_t (``"dp"``, ``"windowed"``, the default)."""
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
