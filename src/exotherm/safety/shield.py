"""The shield: the DP-table action bound a = min(a_RL, a_max(C_A, T, t, jumped)) in JAX, in training and at deployment.

    flt, data, table = run_shield(model, task, margin=1.0, noise_sigmas=3.0)   # Shield, ShieldData, ShieldTable

The table a_max [-] is read off the DP's action levels on the eval-mode grid (:mod:`exotherm.oracle.tables`)
from the worst-case margins of the DP's sets (:mod:`exotherm.oracle.robust_set`): an action is safe when
every successor, with or without the +20 K jump in this step (only where it can come, for the window-aware
set), keeps ``margin`` [K] to T_hard and stays in the set.  At run time the shield reads the noisy
measurement (the smallest a_max over the grid corners around it) and detects the jump as the
DP-reward-obs controller does (:mod:`exotherm.task.jump`).  Design and measurements: docs/control.md
("Shielded training").
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution, StateGrid, bilinear
from exotherm.oracle.robust_set import cached, eval_tables, robust_set, window_of, windowed
from exotherm.oracle.robust_set import is_cached as robust_cached
from exotherm.oracle.tables import Tables, step_from
from exotherm.oracle.viability import Viability, WindowedViability
from exotherm.safety import DEFAULT_SAFE_SET, check_safe_set, widen_window
from exotherm.task import jump
from exotherm.task.config import TaskConfig

Array = Any

#: A measured jump of T this much above the one-step prediction marks the disturbance [K]
#: (owned by :mod:`exotherm.task.jump`, the detector's module).
JUMP_DETECT_K = jump.JUMP_DETECT_K


@dataclass(frozen=True)
class ShieldTable:
    """The largest safe action per grid state, before and after the jump (NumPy)."""

    ca: np.ndarray  # (n_ca,) grid of C_A [mol/L]
    T: np.ndarray  # (n_T,) grid of T [K]
    # (R, n_ca * n_T) float32 in [-1, 1]: rows 0..R-2 before the jump at step min(t, R - 2), row R-1 after it;
    # time-blind R = 2 ([before, after]); window-aware R = hi + 3 (row hi + 1: past the window)
    a_max: np.ndarray
    safe_any: np.ndarray  # (R, n_ca * n_T) bool: some action level is safe (the state is viable)
    not_interval: tuple[int, int]  # grid states whose safe levels are not [-1, a_max] (before, after)
    margin: float  # [K]
    level_step: float  # spacing of the action levels (the table's conservatism)

    def data(self) -> ShieldData:
        return ShieldData(jnp.asarray(self.ca, jnp.float32), jnp.asarray(self.T, jnp.float32),
                          jnp.asarray(self.a_max, jnp.float32))


class ShieldData(NamedTuple):
    """The shield's arrays as a JAX pytree (the jitted program's data, not a constant of it)."""

    ca: Array
    T: Array
    a_max: Array


class ShieldState(NamedTuple):
    """The detector's memory within one episode."""

    t: Array  # () int32 steps taken
    jumped: Array  # () bool: the jump has been seen (or must have happened)
    T_pred: Array  # () float32 one-step prediction of the next measured T [K] (inf at reset)


def safe_margins(tables: Tables, v: Viability) -> tuple[np.ndarray, np.ndarray]:
    """Worst-case successor margins (n_x, n_levels) [K] of every grid state and action level, before/after the jump."""
    hard = tables.task.hard_limit
    b0, bj = tables.no_jump, tables.jump

    def interp(W: np.ndarray, br: Any) -> np.ndarray:
        return (W[br.idx] * br.w).sum(-1)

    s0 = np.minimum(np.minimum(hard - b0.T1, interp(v.w0, b0)), np.minimum(hard - bj.T1, interp(v.w1, bj)))
    s1 = np.minimum(hard - b0.T1, interp(v.w1, b0))
    return s0, s1


def largest_safe(s: np.ndarray, levels: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray, int]:
    """a_max (n_x,), whether any level is safe (n_x,), and how many states' safe levels are not a prefix."""
    safe = s >= margin
    prefix = np.cumprod(safe, axis=1).astype(bool)
    n_prefix = prefix.sum(axis=1)
    any_safe = safe.any(axis=1)
    a_max = np.where(n_prefix > 0, levels[np.maximum(n_prefix - 1, 0)], levels[0])
    return a_max.astype(np.float32), any_safe, int(((safe != prefix).any(axis=1) & any_safe).sum())


def windowed_margins(tables: Tables, W: WindowedViability) -> list[np.ndarray]:
    """Worst-case successor margins (n_x, n_levels) [K] per row of the window-aware shield: step t = 0..hi + 1
    before the jump (the jump branch only where it can come, lo <= t <= hi; the successor in S_{t+1}), then after it."""
    hard = tables.task.hard_limit
    b0, bj = tables.no_jump, tables.jump
    lo, hi = W.window

    def interp(w: np.ndarray, br: Any) -> np.ndarray:
        return (w[br.idx] * br.w).sum(-1)

    jump = np.minimum(hard - bj.T1, interp(W.w1, bj))
    rows = []
    for t in range(hi + 2):
        stay = np.minimum(hard - b0.T1, interp(W.w0[W.row(t + 1)], b0))
        rows.append(np.minimum(stay, jump) if lo <= t <= hi else stay)
    return rows + [np.minimum(hard - b0.T1, interp(W.w1, b0))]


def shield_table(tables: Tables, v: Viability | WindowedViability, margin: float) -> ShieldTable:
    """The shield of eval-mode ``tables`` and their robust viability ``v`` (or the window-aware set); successors
    keep ``margin`` [K].  ``not_interval``: summed over the rows before the jump, and the row after it."""
    levels = np.asarray(tables.levels, np.float64)
    margins = windowed_margins(tables, v) if isinstance(v, WindowedViability) else safe_margins(tables, v)
    out = [largest_safe(s, levels, margin) for s in margins]
    return ShieldTable(ca=tables.grid.ca.copy(), T=tables.grid.T.copy(), a_max=np.stack([o[0] for o in out]),
                       safe_any=np.stack([o[1] for o in out]),
                       not_interval=(sum(o[2] for o in out[:-1]), out[-1][2]),
                       margin=float(margin), level_step=float(levels[1] - levels[0]))


SHIELD_KIND = "shield"  # its files in the oracle's disk cache (exotherm.oracle.robust_set)


def _shield_arrays(t: ShieldTable) -> dict[str, np.ndarray]:
    return {"ca": t.ca, "T": t.T, "a_max": t.a_max, "safe_any": t.safe_any,
            "not_interval": np.asarray(t.not_interval, np.int64), "margin": np.asarray(t.margin, np.float64),
            "level_step": np.asarray(t.level_step, np.float64)}


def _shield_from(z: Any) -> ShieldTable:
    n = z["ca"].size * z["T"].size
    rows = z["a_max"].shape[0]
    if (rows < 2 or z["a_max"].shape != (rows, n) or z["safe_any"].shape != (rows, n)
            or z["not_interval"].shape != (2,)):
        raise ValueError("the arrays' shapes do not match the grid")
    return ShieldTable(ca=z["ca"], T=z["T"], a_max=z["a_max"], safe_any=z["safe_any"].astype(bool),
                       not_interval=(int(z["not_interval"][0]), int(z["not_interval"][1])),
                       margin=float(z["margin"]), level_step=float(z["level_step"]))


def _extra(task: TaskConfig, margin: float, safe_set: str) -> dict[str, Any]:
    """The cache key's extras: the time-blind shield keeps its earlier key, the window-aware one adds its window."""
    extra: dict[str, Any] = {"margin": float(margin)}
    if check_safe_set(safe_set) == "windowed":
        extra.update(safe_set="windowed", window=list(window_of(task)))
    return extra


def build_shield(model: CSTRParams, task: TaskConfig, margin: float,
                 res: Resolution = DEFAULT_RESOLUTION, progress: Any = None,
                 safe_set: str = DEFAULT_SAFE_SET) -> ShieldTable:
    """The shield of ``task``'s model on the DP's eval-mode tables, successors keep ``margin`` [K].

    ``safe_set="windowed"`` (default): a_max(C_A, T, t, jumped) from S_t of ``task``'s own disturbance window
    (train mode 40-60, eval mode 60-80; :func:`exotherm.oracle.robust_set.windowed`); ``"robust"``: the
    time-blind a_max(C_A, T, jumped) of the jump-at-any-step set.  The tables and sets come from
    :mod:`exotherm.oracle.robust_set` (shared with the safety filter); the table itself is cached per process
    and on disk (``robust_set.cached``).  ``progress``: callable(done, total), while the tables are built.
    """
    extra = _extra(task, margin, safe_set)

    def build() -> ShieldTable:
        if safe_set == "windowed":
            return shield_table(eval_tables(model, task, res, progress), windowed(model, task, res), margin)
        return shield_table(*robust_set(model, task, res, progress), margin)

    return cached(SHIELD_KIND, model, task, res, build, _shield_arrays, _shield_from, **extra)


def is_cached(model: CSTRParams, task: TaskConfig, margin: float,
              res: Resolution = DEFAULT_RESOLUTION, safe_set: str = DEFAULT_SAFE_SET) -> bool:
    """Whether :func:`build_shield` returns without building (this process or the disk cache has it)."""
    return robust_cached(SHIELD_KIND, model, task, res, **_extra(task, margin, safe_set))


@dataclass(frozen=True)
class Shield:
    """The shield as pure JAX functions on ONE measurement (static: the env it guards).

    ``task`` is the guarded environment's task (its disturbance window drives the detector: the time-blind
    shield of :func:`run_shield` gets one whose window spans the episode, so only the innovation raises its flag);
    the table (:class:`ShieldData`) is passed as data.
    """

    model: CSTRParams
    task: TaskConfig
    sigmas: float = 0.0  # half-width of the box of measurements checked, in noise standard deviations

    def init(self, data: ShieldData) -> ShieldState:
        return ShieldState(jnp.zeros((), jnp.int32), jnp.zeros((), bool), jnp.full((), jnp.inf, jnp.float32))

    def a_max(self, data: ShieldData, state: ShieldState, obs: Array) -> Array:
        """The largest action the shield lets through at measurement ``obs`` = [C_A, T, ...], ()."""
        grid = StateGrid(ca=data.ca, T=data.T)
        d_ca, d_T = (self.sigmas * s for s in self.task.obs_noise_std)
        ca = obs[0] + jnp.array([0.0, -d_ca, -d_ca, d_ca, d_ca], jnp.float32)
        T = obs[1] + jnp.array([0.0, -d_T, d_T, -d_T, d_T], jnp.float32)
        idx, _, _ = bilinear(grid, ca.astype(jnp.float32), T.astype(jnp.float32), jnp)
        R = data.a_max.shape[0]  # 2: time-blind; hi + 3: the row of step t (clamped past the window)
        if R == 2:
            table = jnp.where(state.jumped, data.a_max[1], data.a_max[0])
        else:
            table = data.a_max[jnp.where(state.jumped, R - 1, jnp.minimum(state.t, R - 2))]
        return jnp.min(table[idx])

    def apply(self, data: ShieldData, state: ShieldState, obs: Array, a_rl: Array) -> tuple[Array, ShieldState, Array]:
        """(applied action (1,), next state, |a - a_RL| ()) for a proposal ``a_rl`` (1,) at measurement ``obs``."""
        state = state._replace(jumped=jump_seen(state.t, state.jumped, state.T_pred, obs[1], self.task))
        proposal = jnp.clip(a_rl, -1.0, 1.0)
        a = jnp.minimum(proposal, self.a_max(data, state, obs)).astype(jnp.float32)
        T_pred = predict_T(obs[0:1], obs[1:2], a, self.model, self.task)[0]
        return a, ShieldState(state.t + 1, state.jumped, T_pred), jnp.abs(proposal - a)[0]


def predict_T(ca: Array, T: Array, a: Array, model: CSTRParams, task: TaskConfig) -> Array:
    """The environment's next T [K] from a measured (C_A, T) under ``a`` without a jump (JAX)."""
    return step_from(ca, T, a, False, model, task)[1]


def jump_seen(t: Array, jumped: Array, T_pred: Array, T_meas: Array, task: TaskConfig) -> Array:
    """Whether the jump has happened, as far as a controller on the measurement can tell.

    A measured T more than :data:`JUMP_DETECT_K` above the one-step prediction, or a step past
    the disturbance window of ``task`` (the jump of step k is applied at the start of step k).
    """
    return jump.flag(jump.DetectorState(t, jumped, T_pred), T_meas, task, jnp)


def run_shield(model: CSTRParams, task: TaskConfig, margin: float, noise_sigmas: float,
               progress: bool = True, safe_set: str = "windowed",
               res: Resolution = DEFAULT_RESOLUTION) -> tuple[Any, Any, Any]:
    """(Shield guarding ``task``, its data, its table) for the DP's grid ``res`` (default: the oracle's);
    progress on stderr.

    ``margin`` [K] and ``noise_sigmas``: see ``shield_cfgs`` (docs/control.md, "Shielded training");
    ``safe_set``: ``"windowed"`` (a_max(C_A, T, t, jumped) of ``task``'s own disturbance window) or
    ``"robust"`` (time-blind).
    """
    t0 = time.perf_counter()
    fresh = not is_cached(model, task, margin, res, safe_set=safe_set)
    bar = None
    if progress and fresh:
        grid = "the default grid (about a minute of CPU)" if res == DEFAULT_RESOLUTION else str(res)
        print(f"shield: the DP's tables and robust viability set on {grid}, once "
              "(then in the oracle's disk cache, docs/oracle.md)", file=sys.stderr)
        bar = tqdm(total=None, desc="shield: DP tables", unit="state", unit_scale=True, dynamic_ncols=True,
                   mininterval=1.0, file=sys.stderr)

    def report(done: int, total: int) -> None:
        if bar is not None:
            bar.total = total
            bar.update(done - bar.n)

    try:
        table = build_shield(model, task, float(margin), res, progress=None if bar is None else report,
                             safe_set=safe_set)
    finally:
        if bar is not None:
            bar.close()
    if progress and fresh:
        n = table.safe_any.sum(axis=1)
        print(f"shield ({safe_set} set): margin {table.margin} K, viable grid states {n[0]} before (step 0) / "
              f"{n[-1]} after the jump of "
              f"{table.a_max.shape[1]}, safe sets not of the form [-1, a_max]: {table.not_interval[0]} / "
              f"{table.not_interval[1]}, built in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    # the time-blind set assumes the jump may come at any step: its detector must not infer it from the window's end
    guarded = task if safe_set == "windowed" else widen_window(task, task.horizon)
    return Shield(model=model, task=guarded, sigmas=float(noise_sigmas)), table.data(), table


__all__ = ["JUMP_DETECT_K", "Shield", "ShieldData", "ShieldState", "ShieldTable", "build_shield",
           "is_cached", "jump_seen", "largest_safe", "predict_T", "run_shield", "safe_margins", "shield_table"]
