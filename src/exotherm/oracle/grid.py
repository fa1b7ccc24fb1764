"""The state and action grids of the dynamic programme, and bilinear interpolation on them.

The DP state is (C_A [mol/L], T [K]) on a tensor grid whose axes need not be uniform
(the default is finer where the reactor is controlled, 0.5 K, and coarser above
T_hard where an eval-mode runaway passes through).  Values between grid points are
bilinear interpolates; outside the grid they are clamped to its edge, and the tables
record how far outside a transition from a reachable state landed, so that a grid too
small is reported, never silently used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

Array = Any

# Memory (bytes) one state-candidate-branch entry of the transition tables costs:
# 4 int32 indices + 4 float32 weights + reward, cost, next C_A, next T (float32) + terminal flag.
BYTES_PER_ENTRY = 4 * 4 + 4 * 4 + 4 * 4 + 1
T_MARGIN = 5.0  # [K] below the lowest reachable temperature


def energy_bound(model: CSTRParams, task: TaskConfig) -> float:
    """An invariant bound H_b on H = T + g C_A (g = -dH_r/(rho Cp), the adiabatic rise per mol/L) [K].

    dH/dt = (q/V)(T_f + g C_Af - H) + (UA/(V rho Cp))(T_c - T).  While C_A <= C_Af (invariant) and
    T < T_c <= Tc_max, H < Tc_max + g C_Af; where T >= T_c the last term is <= 0.  So no trajectory
    crosses H = max(T0_max + g CA0_max, Tc_max + g C_Af, T_f + g C_Af) upwards, and the one jump adds
    ``disturbance_magnitude``.  Every state an episode reaches has T + g C_A <= H_b.
    """
    g = -model.delta_H / (model.rho * model.Cp)
    base = max(task.init_T_range[1] + g * task.init_CA_range[1], model.Tc_max + g * model.C_Af,
               model.T_f + g * model.C_Af)
    return base + task.disturbance_magnitude


def lowest_temperature(model: CSTRParams, task: TaskConfig) -> float:
    """A lower bound on T [K]: the reaction only heats, so T >= its no-reaction full-cooling rest point."""
    flow, cool = model.q / model.V, model.UA / (model.V * model.rho * model.Cp)
    rest = (flow * model.T_f + cool * model.Tc_min) / (flow + cool)
    return min(rest, task.init_T_range[0])


@dataclass(frozen=True)
class Resolution:
    """How fine the DP is: C_A points, T spacing below/above ``T_hard`` [K], action levels."""

    n_ca: int = 61
    dT: float = 0.5  # T spacing up to T_hard [K]
    dT_hot: float = 1.5  # T spacing above T_hard (eval mode only) [K]
    n_actions: int = 41  # uniform levels in [-1, 1] (train mode adds the exact crossing actions)

    def __post_init__(self) -> None:
        for name in ("n_ca", "n_actions"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
                raise ValueError(f"Resolution.{name} must be an integer >= 2, got {v!r}")
        for name in ("dT", "dT_hot"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"Resolution.{name} must be a positive number [K], got {v!r}")

    def refined(self, factor: int = 2) -> Resolution:
        """A grid ``factor`` times as fine on every axis (the convergence check)."""
        return Resolution(n_ca=(self.n_ca - 1) * factor + 1, dT=self.dT / factor, dT_hot=self.dT_hot / factor,
                          n_actions=(self.n_actions - 1) * factor + 1)


DEFAULT_RESOLUTION = Resolution()


@dataclass(frozen=True, eq=False)  # identity hash: a jit-static argument holding arrays
class StateGrid:
    """Tensor grid over (C_A, T); state index = i_ca * n_T + i_T."""

    ca: np.ndarray  # (n_ca,) ascending [mol/L]
    T: np.ndarray  # (n_T,) ascending [K]

    @property
    def shape(self) -> tuple[int, int]:
        return (self.ca.size, self.T.size)

    @property
    def size(self) -> int:
        return self.ca.size * self.T.size

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(C_A, T) of every grid point, flattened in state-index order."""
        ca, T = np.meshgrid(self.ca, self.T, indexing="ij")
        return ca.ravel(), T.ravel()


def _axis(lo: float, hi: float, step: float) -> np.ndarray:
    n = int(np.ceil((hi - lo) / step - 1e-9)) + 1
    return np.linspace(lo, lo + (n - 1) * step, n)


def make_grid(model: CSTRParams, task: TaskConfig, res: Resolution = DEFAULT_RESOLUTION) -> StateGrid:
    """The grid of ``task``'s mode: train up to T_hard (above it episodes end), eval up to the energy bound.

    C_A covers [0, C_Af] and T [lowest_temperature - 5 K, ...]: no state of an episode leaves the
    grid (eval mode: no state with T + g C_A <= energy_bound, see :func:`reachable`).
    """
    lo_c, hi_c = task.init_CA_range
    if hi_c > model.C_Af or lo_c < 0:
        raise ValueError(f"the DP grid covers C_A in [0, C_Af = {model.C_Af}], but task.init_CA_range is "
                         f"{task.init_CA_range}")
    if task.init_T_range[1] + task.disturbance_magnitude >= task.divergence_temperature:
        raise ValueError(f"task.init_T_range {task.init_T_range} plus the jump reaches the divergence bound")
    ca = np.linspace(0.0, model.C_Af, res.n_ca)
    floor = np.floor(lowest_temperature(model, task) - T_MARGIN)
    cold = _axis(floor, task.hard_limit, res.dT)
    if task.terminates_early:
        T = cold
    else:
        hot = _axis(cold[-1], max(energy_bound(model, task), cold[-1] + res.dT_hot), res.dT_hot)
        T = np.concatenate([cold, hot[1:]])
    return StateGrid(ca=ca, T=T)


def reachable(grid: StateGrid, model: CSTRParams, task: TaskConfig) -> np.ndarray:
    """Grid states inside the invariant T + g C_A <= energy_bound (all an episode can visit), (n_x,) bool."""
    ca, T = grid.points()
    g = -model.delta_H / (model.rho * model.Cp)
    return T + g * ca <= energy_bound(model, task) + 1e-9


def action_levels(res: Resolution) -> np.ndarray:
    return np.linspace(-1.0, 1.0, res.n_actions)


def bilinear(grid: StateGrid, ca: Array, T: Array, xp: Any = np) -> tuple[Array, Array, Array]:
    """Corner indices (..., 4), weights (..., 4) and the distance outside the grid (...) [grid units].

    Works with NumPy or JAX arrays (``xp``); the axes may be non-uniform.
    """
    ax_c, ax_t = xp.asarray(grid.ca, dtype=ca.dtype), xp.asarray(grid.T, dtype=T.dtype)
    n_c, n_t = grid.shape

    def locate(axis: Array, x: Array, n: int) -> tuple[Array, Array, Array]:
        i = xp.clip(xp.searchsorted(axis, x, side="right") - 1, 0, n - 2)
        lo, hi = axis[i], axis[i + 1]
        f = (x - lo) / (hi - lo)
        outside = xp.where(i == 0, xp.maximum(-f, 0.0), 0.0) + xp.where(i == n - 2, xp.maximum(f - 1.0, 0.0), 0.0)
        return i, xp.clip(f, 0.0, 1.0), outside

    i, fc, oc = locate(ax_c, ca, n_c)
    j, ft, ot = locate(ax_t, T, n_t)
    base = i * n_t + j
    idx = xp.stack([base, base + 1, base + n_t, base + n_t + 1], axis=-1).astype(xp.int32)
    w = xp.stack([(1 - fc) * (1 - ft), (1 - fc) * ft, fc * (1 - ft), fc * ft], axis=-1)
    return idx, w, oc + ot


def table_bytes(grid: StateGrid, n_candidates: int, horizon: int) -> int:
    """Memory the DP needs: transition tables (2 branches) + value tables (3 x horizon x 2 flags)."""
    tables = 2 * grid.size * n_candidates * BYTES_PER_ENTRY
    values = 3 * (horizon + 1) * 2 * grid.size * 4 + horizon * 2 * grid.size * 2
    return tables + values
