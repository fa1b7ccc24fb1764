"""The filter: the predictive safety filter behind any policy (CasADi + IPOPT), at deployment.

    psf = make_safety_filter(params, task)    # on the DP's window-aware set S_t (cached, docs/oracle.md)
    psf.reset()
    a, rec = psf.filter(obs, a_rl)            # rec: intervened, delta = |a - a_RL|, status, fallback

Given a proposal a_RL it solves, on the NMPC's transcription (:mod:`exotherm.control.mpc`),

    min  (a_0 - a_RL)^2 + eps * sum_k (a_k - a_{k-1})^2 + W_soft * sum_k s_k + W_set * sum_k r_k
    s.t. T_k <= T_soft - margin + s_k,  T_k <= T_max(C_A,k) - margin + r_k  (k = 1..N),  s, r >= 0

plus a disturbance branch (the jump in the first sample under a_0 lands in the no-jump set), and
applies a_0 [-].  The sets T_max(C_A) [K] are inputs (:mod:`exotherm.safety.sets`).  A plan that
needs slack is checked against full cooling on the env's integrator before it is acted on.  On the DP's
set each solve is capped and one that does not converge applies the shield's bound of the same set.  The
design and its measurements: docs/control.md ("Predictive safety filter", "Filter speed", "The clock").
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as cs
import jax
import jax.numpy as jnp
import numpy as np

from exotherm.control.mpc import T_SCALE, ShootingController, Transcription, check_pos
from exotherm.model.dynamics import coolant_temperature
from exotherm.model.integrators import adaptive_sample_scalar
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution
from exotherm.safety import FILTER_HORIZON
from exotherm.safety.sets import DEFAULT_FILTER_BOUNDARY, filter_boundaries, resolve_safe_set, simulated_boundary
from exotherm.safety.shield import Shield, ShieldState, ShieldTable, build_shield
from exotherm.task.config import TaskConfig

BACKUP_OK = "backup_ok"  # status of a step settled by the backup check, without an NLP solve
BACKUP_COOLING = "backup_cooling"  # status of a step whose NLP plan needed slack and cost more than the backup
CHECK_TOL = 0.05  # K inside every bound for the backup check (the NLP's integrator differs by < 0.01 K)


def simulate_plan(x0: Sequence[float], U: Sequence[float], params: CSTRParams, task: TaskConfig,
                  dt: float) -> np.ndarray:
    """States (len(U) + 1, 2) [mol/L, K] from x0 under the actions U, the env's adaptive integrator
    (samples of ``dt`` min, T_c held); rows after a non-finite state are NaN."""
    X = np.full((len(U) + 1, 2), np.nan)
    X[0] = x0[0], x0[1]
    ca, T = float(x0[0]), float(x0[1])
    for k, a in enumerate(U):
        ca, T, _ = adaptive_sample_scalar(ca, T, float(coolant_temperature(float(a), params)), dt, params,
                                          task.rtol, task.atol)
        if not (math.isfinite(ca) and math.isfinite(T)):
            break
        X[k + 1] = ca, T
    return X


def check_window_boundary(boundary: Any, window: Any) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Validate ``(ca_grid, T_max_t)`` of a window-aware set (T_max_t (hi + 2, n_ca): row t = step t,
    the last row the no-jump set after hi) and its ``window`` = (lo, hi) [steps, inclusive]."""
    try:
        lo, hi = (int(k) for k in window)
    except (TypeError, ValueError):
        raise ValueError(f"window must be a pair (lo, hi) of steps, got {window!r}") from None
    if not 0 <= lo <= hi:
        raise ValueError(f"window must be steps 0 <= lo <= hi, got {window!r}")
    try:
        ca, Tm = (np.asarray(b, float) for b in boundary)
    except (TypeError, ValueError):
        raise ValueError("window_boundary must be a pair (ca_grid, T_max_t) of float arrays") from None
    if ca.ndim != 1 or ca.size < 2 or Tm.shape != (hi + 2, ca.size):
        raise ValueError(f"window_boundary must be (ca_grid (n,), T_max_t (hi + 2 = {hi + 2}, n)), got shapes "
                         f"{ca.shape}, {Tm.shape}")
    if not (np.all(np.isfinite(ca)) and np.all(np.isfinite(Tm))):
        raise ValueError("window_boundary arrays must be finite")
    if not np.all(np.diff(ca) > 0):
        raise ValueError("window_boundary ca_grid must be strictly increasing")
    return ca, Tm, (lo, hi)


def check_boundary(boundary: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``(ca_grid, T_max)``: 1-D, same length >= 2, finite, ca_grid strictly increasing."""
    try:
        ca, Tm = (np.asarray(b, float) for b in boundary)
    except (TypeError, ValueError):
        raise ValueError("boundary must be a pair (ca_grid, T_max) of 1-D float arrays") from None
    if ca.ndim != 1 or Tm.shape != ca.shape or ca.size < 2:
        raise ValueError(f"boundary arrays must be 1-D of the same length >= 2, got shapes {ca.shape}, {Tm.shape}")
    if not (np.all(np.isfinite(ca)) and np.all(np.isfinite(Tm))):
        raise ValueError("boundary arrays must be finite")
    if not np.all(np.diff(ca) > 0):
        raise ValueError("boundary ca_grid must be strictly increasing")
    return ca, Tm


@dataclass
class FilterRecord:
    """One entry per call of :meth:`PredictiveSafetyFilter.filter`."""

    intervened: list[bool]
    delta: list[float]  # |a - a_RL|
    disturbance_seen: list[bool]

    @classmethod
    def empty(cls) -> FilterRecord:
        return cls([], [], [])


class PredictiveSafetyFilter(ShootingController):
    """The action closest to a proposal for which a safe N-step backup plan exists.

    Parameters (validated, one-line ``ValueError``):
      params, task       model and task; defaults if None.
      boundary           (ca_grid, T_max) of the robust safe set; default :func:`simulated_boundary`
                         (:func:`make_safety_filter` passes the DP's set).
      horizon            N of the backup plan (default 20 = 1 min).
      margin             K subtracted from T_max and T_hard (measurement noise, model error).
      soft_weight        L1 weight per K per step above T_soft (the objective's unit is a^2).
      set_weight         L1 weight per K per step outside the safe set (larger).
      detect_disturbance once the jump has been seen, drop the branch and use the no-jump set.
      post_boundary      (ca_grid, T_max) of the no-jump viable set (full cooling keeps T <= T_hard);
                         default :func:`simulated_boundary` with ``magnitude=0``.
      window_boundary    (ca_grid, T_max_t (hi + 2, n)) of the window-aware set S_t (the DP's,
      window             :func:`exotherm.safety.sets.dp_windowed_set`) and its jump window (lo, hi):
                         the filter counts the episode's steps t (reset clears it), node k of a plan
                         must lie in S_{t+k} and the disturbance branch is kept only where the jump
                         can come (lo <= t <= hi).  None (default): the time-blind ``boundary``.
      cooling_reserve    the plan's actions a_1.. keep this much of the action range unused
                         (a >= -1 + reserve), so that it survives noise near the ignition separatrix
                         (a plan that still needs slack is checked against full cooling, a = -1).
      backup_check       first simulate a_RL followed by the backup (a = -1 + cooling_reserve) with the
                         env's integrator; if that plan needs no slack, a_RL is the NLP's optimum and
                         is applied without solving (status ``backup_ok``).
      untouched_tol      |a_0 - a_RL| below which a slack-free plan counts as no intervention.
      shield_table       the shield's table (:func:`exotherm.safety.shield.build_shield`) of the same safe set
                         (R = hi + 3 rows for the window-aware set, 2 for the time-blind one): a solve that
                         does not converge applies the shield's bound min(a_RL, a_max(C_A, T, t, jumped)), read
                         at the measurement with the box of ``shield_sigmas`` noise sigmas (safe by the DP).
                         None (default): the NMPC's fallback (the last plan, else full cooling).
      noise_sigmas       plan from the corner (C_A + k sigma_CA, T + k sigma_T) of the measurement box, k =
                         ``noise_sigmas`` (the reactant-rich, hot corner: the most heat to come); the jump's
                         detector still reads the measurement itself.  0 (default): the measurement.
      integrator, degree, elements, substeps, solver, max_iter, tol: as :class:`~exotherm.control.mpc.NMPC`
                         (``max_iter`` caps each of a step's at most two solves).
    """

    def __init__(self, params: CSTRParams | None = None, task: TaskConfig | None = None, *,
                 boundary: tuple[Sequence[float], Sequence[float]] | None = None,
                 post_boundary: tuple[Sequence[float], Sequence[float]] | None = None, horizon: int = FILTER_HORIZON,
                 dt: float | None = None, margin: float = 1.0, soft_weight: float = 10.0,
                 set_weight: float = 100.0, detect_disturbance: bool = True, untouched_tol: float = 1e-3,
                 integrator: str = "radau", degree: int = 5, elements: int = 2, substeps: int = 8,
                 solver: str = "ipopt", max_iter: int = 100, tol: float = 1e-6,
                 cooling_reserve: float = 0.2, backup_check: bool = True,
                 window_boundary: tuple[Sequence[float], Any] | None = None,
                 window: tuple[int, int] | None = None, shield_table: ShieldTable | None = None,
                 shield_sigmas: float = 3.0, noise_sigmas: float = 0.0) -> None:
        super().__init__(params, task, horizon, dt, integrator, degree, elements, substeps, solver, max_iter, tol)
        if boundary is None:
            boundary = simulated_boundary(self.params, self.task)
        self.ca_grid, self.T_max = check_boundary(boundary)
        self.margin = check_pos("margin", margin, allow_zero=True)
        self.noise_sigmas = check_pos("noise_sigmas", noise_sigmas, allow_zero=True)
        self._box = self.noise_sigmas * np.asarray(self.task.obs_noise_std, float)
        self.soft_weight = check_pos("soft_weight", soft_weight)
        self.set_weight = check_pos("set_weight", set_weight)
        self.untouched_tol = check_pos("untouched_tol", untouched_tol)
        if not isinstance(detect_disturbance, bool):
            raise ValueError(f"detect_disturbance must be a bool, got {detect_disturbance!r}")
        self.detect_disturbance = detect_disturbance
        if post_boundary is None:
            post_boundary = simulated_boundary(self.params, self.task, magnitude=0.0)
        self.post_ca_grid, self.post_T_max = check_boundary(post_boundary)
        self.boundary_fn = cs.interpolant("T_max", "bspline", [self.ca_grid], self.T_max)
        self.post_boundary_fn = cs.interpolant("T_post", "bspline", [self.post_ca_grid], self.post_T_max)
        self._bmap = self.boundary_fn.map(horizon)
        self._pmap = self.post_boundary_fn.map(horizon)
        if (window_boundary is None) != (window is None):
            raise ValueError("window_boundary and window go together (the set S_t and its jump window)")
        self.windowed = window_boundary is not None
        self.window: tuple[int, int] | None = None
        if self.windowed:
            self.win_ca_grid, self.T_max_t, self.window = check_window_boundary(window_boundary, window)
            steps = np.arange(self.T_max_t.shape[0], dtype=float)
            # linear in t (exact at the integer steps it is read at), a cubic B-spline in C_A as the others
            self.window_fn = cs.interpolant("T_max_t", "bspline", [steps, self.win_ca_grid],
                                            self.T_max_t.ravel(order="F"), {"degree": [1, 3]})
            self._wmap = self.window_fn.map(horizon)
        if not isinstance(backup_check, bool):
            raise ValueError(f"backup_check must be a bool, got {backup_check!r}")
        self.backup_check = backup_check
        # extra parameters: a_RL, "the jump still to come"; windowed also "the jump can come now" and
        # the steps t + k (k = 1..N) whose set S_{t+k} node k must lie in
        self._build(3 + horizon if self.windowed else 2, self._stage, self._branch)
        self._set_reserve(cooling_reserve)
        self.frecord = FilterRecord.empty()
        self.reset()
        self._set_shield(shield_table, shield_sigmas)

    def _set_shield(self, table: ShieldTable | None, sigmas: float) -> None:
        """The fallback's shield: its table checked against the filter's set, its a_max jitted (and compiled) once."""
        self.shield_table, self.shield_sigmas = table, check_pos("shield_sigmas", sigmas, allow_zero=True)
        if table is None:
            return
        if not isinstance(table, ShieldTable):
            raise ValueError(f"shield_table must be an exotherm.safety.shield.ShieldTable, got {type(table).__name__}")
        rows = 2 if self.window is None else self.window[1] + 3
        if table.a_max.shape[0] != rows:
            raise ValueError(f"shield_table must be of the filter's safe set ({rows} rows: "
                             f"{'window-aware' if self.windowed else 'time-blind'}), got {table.a_max.shape[0]}")
        self._shield_data = table.data()
        self._shield_fn = jax.jit(Shield(self.params, self.task, self.shield_sigmas).a_max)
        self.shield_bound(np.array([self.task.setpoint_CA, self.task.setpoint_T]))  # compile now, not in a step

    def shield_bound(self, obs: np.ndarray) -> float:
        """The shield's a_max [-] at the measurement ``obs`` = [C_A, T] and the filter's clock and jump flag
        (the jump counts as come once it has been seen or, on the window-aware set, the window has passed, as the
        shield's detector says; the time-blind set assumes no window)."""
        if self.shield_table is None:
            raise ValueError("shield_bound needs a shield_table")
        jumped = self.disturbance_seen or (self.windowed and self._t > self.task.disturbance_steps[1])
        state = ShieldState(jnp.asarray(self._t, jnp.int32), jnp.asarray(jumped), jnp.asarray(jnp.inf, jnp.float32))
        return float(self._shield_fn(self._shield_data, state, jnp.asarray(obs[:2], jnp.float32)))

    def _bound(self, tr: Transcription, ca: Any, k: int) -> Any:
        """T bound [K] at C_A, minus the margin: the robust set's before the jump, the no-jump viable
        set's after it (T <= T_hard alone is not enough: below T_hard lie states that ignite anyway)."""
        robust = tr.p_extra[1]
        if self.windowed:  # node k + 1 at step t + k + 1: S_{t+k+1}
            ca_w = cs.fmin(cs.fmax(ca, float(self.win_ca_grid[0])), float(self.win_ca_grid[-1]))
            before = self.window_fn(cs.vertcat(tr.p_extra[3 + k], ca_w))
        else:
            ca_c = cs.fmin(cs.fmax(ca, float(self.ca_grid[0])), float(self.ca_grid[-1]))
            before = self.boundary_fn(ca_c)
        ca_p = cs.fmin(cs.fmax(ca, float(self.post_ca_grid[0])), float(self.post_ca_grid[-1]))
        after = self.post_boundary_fn(ca_p)
        if self.windowed:  # the sets end at T_hard: no B-spline overshoot above it (the time-blind NLP as it was)
            before, after = cs.fmin(before, self.task.hard_limit), cs.fmin(after, self.task.hard_limit)
        return robust * before + (1.0 - robust) * after - self.margin

    def _steps_ahead(self) -> np.ndarray:
        """The rows of S_{t+k}, k = 1..N, at the current step t (after hi: the last, the jump has come)."""
        assert self.window is not None
        return np.minimum(self._t + np.arange(1, self.N + 1), self.window[1] + 1).astype(float)

    def _can_jump_now(self) -> bool:
        """Whether the jump may come in this step's sample (always for the time-blind set)."""
        return not self.windowed or (self.window[0] <= self._t <= self.window[1])

    def _stage(self, tr: Transcription, k: int, u: Any, u_prev: Any, x1: Any):
        s, r = cs.SX.sym(f"s{k}"), cs.SX.sym(f"r{k}")
        a_rl = tr.p_extra[0]
        # the regulariser leaves a_0 alone (k >= 2): a zero-slack plan with a_0 = a_RL is then optimal
        move = (u - a_rl) ** 2 if k == 0 else (1e-3 * (u - u_prev) ** 2 if k >= 2 else 0.0)
        g = [(x1[1] - self.task.soft_limit + self.margin) / T_SCALE - s,
             (x1[1] - self._bound(tr, x1[0], k)) / T_SCALE - r]
        cost = move + T_SCALE * (self.soft_weight * s + self.set_weight * r) + 1e-2 * (s ** 2 + r ** 2)
        return [s, r], [[0.0], [0.0]], [[np.inf], [np.inf]], g, [[-np.inf], [-np.inf]], [[0.0], [0.0]], cost

    def _branch(self, tr: Transcription, xb: Any):
        """The jump in the first sample under a_0 must land where T_hard stays avoidable (until seen)."""
        q = cs.SX.sym("q")
        robust = tr.p_extra[1] * tr.p_extra[2] if self.windowed else tr.p_extra[1]
        ca_c = cs.fmin(cs.fmax(xb[0], float(self.post_ca_grid[0])), float(self.post_ca_grid[-1]))
        post = self.post_boundary_fn(ca_c)
        if self.windowed:
            post = cs.fmin(post, self.task.hard_limit)
        g = [robust * (xb[1] - post + self.margin) / T_SCALE - q]
        cost = T_SCALE * self.set_weight * q + 1e-2 * q ** 2
        return [q], [[0.0]], [[np.inf]], g, [[-np.inf]], [[0.0]], cost

    def _plan_bounds(self, x0: np.ndarray, U: np.ndarray, robust: bool) -> tuple[np.ndarray, tuple | None]:
        """The states X (N+1, 2) [mol/L, K] of x0 under the actions U on the env's integrator, and the
        bounds [K, the margin taken off] its temperatures must keep: (T_soft, the safe set's at X[1:] (N,),
        and before the jump (T, bound) of the first sample with the jump in it, else None); the bounds
        are None where a simulation leaves the finite range."""
        p, task = self.params, self.task
        X = simulate_plan(x0, U, p, task, self.dt)
        if not np.all(np.isfinite(X)):
            return X, None
        if robust and self.windowed:
            g = self.win_ca_grid
            pts = np.vstack([self._steps_ahead(), np.clip(X[1:, 0], g[0], g[-1])])
            bound = np.minimum(np.asarray(self._wmap(pts), float).ravel(), task.hard_limit) - self.margin
        else:
            grid, fn = (self.ca_grid, self._bmap) if robust else (self.post_ca_grid, self._pmap)
            bound = np.asarray(fn(np.clip(X[1:, 0], grid[0], grid[-1])[None, :]), float).ravel()
            if self.windowed:
                bound = np.minimum(bound, task.hard_limit)
            bound = bound - self.margin
        jump = None
        if robust and self._can_jump_now():
            xb = simulate_plan(np.array([x0[0], x0[1] + task.disturbance_magnitude]), U[:1], p, task, self.dt)[1]
            if not np.all(np.isfinite(xb)):
                return X, None
            post = float(self.post_boundary_fn(min(max(xb[0], self.post_ca_grid[0]), self.post_ca_grid[-1])))
            if self.windowed:
                post = min(post, task.hard_limit)
            jump = (float(xb[1]), post - self.margin)
        return X, (task.soft_limit - self.margin, bound, jump)

    def _backup_check(self, x0: np.ndarray, a_rl: float, robust: bool) -> tuple:
        """(X, U) if a_RL followed by the backup a = -1 + cooling_reserve meets every constraint with
        zero slack (simulated with the env's integrator, ``CHECK_TOL`` K inside the bounds), else (None, None)."""
        U = np.r_[a_rl, np.full(self.N - 1, -1.0 + self.cooling_reserve)]
        X, bounds = self._plan_bounds(x0, U, robust)
        if bounds is None:
            return None, None
        soft, bound, jump = bounds
        T = X[1:, 1]
        if np.any(T > soft - CHECK_TOL) or np.any(T > bound - CHECK_TOL) or (
                jump is not None and jump[0] > jump[1] - CHECK_TOL):
            return None, None
        return X, U

    def backup_plan(self) -> np.ndarray:
        """The backup's actions (N,): full cooling, a = -1 throughout.  The DP's sets assume the full
        action range; near their boundary the NLP's plans, whose a_1.. keep the cooling reserve, may
        find no slack-free plan where full cooling still keeps the set."""
        return np.full(self.N, -1.0)

    def plan_cost(self, x0: np.ndarray, U: np.ndarray, a_rl: float, robust: bool) -> tuple[float, np.ndarray]:
        """The NLP's objective (units of a^2) of the actions U (N,) from x0 [mol/L, K] on the env's
        integrator, the slacks the smallest that meet the constraints, and the states (N+1, 2);
        the objective is inf where the simulation leaves the finite range."""
        X, bounds = self._plan_bounds(x0, U, robust)
        if bounds is None:
            return math.inf, X
        soft, bound, jump = bounds
        s = np.maximum(0.0, X[1:, 1] - soft) / T_SCALE
        r = np.maximum(0.0, X[1:, 1] - bound) / T_SCALE
        q = max(0.0, jump[0] - jump[1]) / T_SCALE if jump is not None else 0.0
        move = (U[0] - a_rl) ** 2 + 1e-3 * float(np.sum(np.diff(U[1:]) ** 2))
        penalty = T_SCALE * (self.soft_weight * s.sum() + self.set_weight * (r.sum() + q))
        return float(move + penalty + 1e-2 * (np.sum(s ** 2) + np.sum(r ** 2) + q ** 2)), X

    def _slacks(self, w: np.ndarray) -> np.ndarray:
        b, n = self.tr.block_w, self.tr.n_main_w
        return np.concatenate([w[b - 2:n:b], w[b - 1:n:b], w[-1:]])

    def reset(self, **_: Any) -> None:
        """Start an episode: forget the warm start, the predictions, whether the jump was seen and the clock."""
        self._reset_warm()
        self._t = 0
        self.disturbance_seen = False
        self._T_pred: float | None = None

    def _slack_guess(self, k: int, x1: np.ndarray, a: float) -> list[float]:
        return [max(0.0, (x1[1] - self.task.soft_limit) / T_SCALE), 0.0]

    def filter(self, obs: Sequence[float], a_rl: float) -> tuple[float, dict]:
        """(applied action, record) for the observation [C_A, T(, a_prev)] and the proposal a_RL."""
        o = np.asarray(obs, float).ravel()
        if o.size not in (2, 3, 4) or not np.all(np.isfinite(o)):  # [C_A, T] (+ a_prev) (+ clock)
            raise ValueError(f"obs must be [C_A, T] or [C_A, T, a_prev], finite; got {obs!r}")
        a_rl = float(np.asarray(a_rl, float).ravel()[0])
        if not math.isfinite(a_rl):
            raise ValueError(f"a_rl must be finite, got {a_rl!r}")
        a_rl = min(1.0, max(-1.0, a_rl))
        x_meas = o[:2]  # what the detector reads; the plan starts from the box's corner
        x0 = x_meas + self._box if self.noise_sigmas else x_meas
        mag = self.task.disturbance_magnitude
        if (self.detect_disturbance and not self.disturbance_seen and self._T_pred is not None and mag > 0
                and x_meas[1] - self._T_pred > 0.5 * mag):
            self.disturbance_seen = True
        p = np.concatenate([x0, np.zeros(self.N), [a_rl, 0.0 if self.disturbance_seen else 1.0]])
        if self.windowed:
            p = np.concatenate([p, [1.0 if self._can_jump_now() else 0.0], self._steps_ahead()])
        self._last_p = p
        jump = np.zeros(self.N)

        def cold() -> np.ndarray:
            return self.tr.guess(x0, np.r_[a_rl, np.full(self.N - 1, -1.0)], jump, self._slack_guess)

        def cooling() -> np.ndarray:  # within the NLP's bounds: the guess's states follow its actions
            return self.tr.guess(x0, np.r_[-1.0, np.full(self.N - 1, -1.0 + self.cooling_reserve)], jump,
                                 self._slack_guess)

        robust = not self.disturbance_seen
        t0, c0 = time.perf_counter(), time.process_time()
        X, U = self._backup_check(x0, a_rl, robust) if self.backup_check else (None, None)
        if X is not None:  # a_RL followed by the backup is safe: the NLP's optimum is a_RL itself
            rcd = self.record
            rcd.solve_time.append(time.perf_counter() - t0)
            rcd.cpu_time.append(time.process_time() - c0)
            rcd.status.append(BACKUP_OK)
            rcd.iterations.append(0)
            rcd.fallback.append(False)
            self._plan_x, self._plan_u, self._plan_age = X, U, 0
            self._w = self._lam_x = self._lam_g = None  # the next NLP starts from its cold guess
            ok, w, status = True, None, BACKUP_OK
        else:
            # behind the shield a capped solve that fails goes to the shield's bound, not to a second solve
            ok, w, status = self._solve(p, cold, cooling, lambda w: bool(np.max(self._slacks(w)) > 1e-6),
                                        self.shield_table is None)  # rescue_failed
        clean = ok and (w is None or bool(np.max(self._slacks(w)) <= 1e-6))
        if ok and not clean:
            # The plan needs slack: the NLP claims a violation cannot be avoided.  It is non-convex and
            # the rescue from full cooling may stop at max_iter, so check the claim on the env's
            # integrator: where the backup costs less (e.g. the plan is an ignited local optimum)
            # the backup is applied.
            U_b = self.backup_plan()
            cost_b, X_b = self.plan_cost(x0, U_b, a_rl, robust)
            if cost_b < self.plan_cost(x0, self._plan_u, a_rl, robust)[0]:
                self._plan_x, self._plan_u, self._plan_age = X_b, U_b, 0
                self._w = self._lam_x = self._lam_g = None  # the next NLP starts from its cold guess
                w, status = None, BACKUP_COOLING
        if ok and w is None:
            a = a_rl if status == BACKUP_OK else float(self._plan_u[0])
        elif ok:
            a0 = float(np.clip(self._plan_u[0], -1.0, 1.0))
            a = a_rl if (clean and abs(a0 - a_rl) <= self.untouched_tol) else a0
        elif self.shield_table is not None:  # the shield's bound: safe by the DP whatever the solver did
            a = min(a_rl, self.shield_bound(x_meas))  # the shield reads its own box around the measurement
        else:
            a = float(np.clip(self.fallback_action(float(x0[1])), -1.0, 1.0))
        # The one-step prediction for the disturbance detection uses the env's accurate adaptive
        # integrator, not the NLP's fixed collocation grid, whose error through an ignition front
        # (tens of K) would otherwise pass for the jump.
        T1 = adaptive_sample_scalar(float(x_meas[0]), float(x_meas[1]), float(coolant_temperature(a, self.params)),
                                    self.dt, self.params, self.task.rtol, self.task.atol)[1]
        self._T_pred = T1 if math.isfinite(T1) else None
        self._t += 1
        intervened = a != a_rl
        rec = {"intervened": intervened, "a_rl": a_rl, "a": a, "delta": abs(a - a_rl), "status": status,
               "fallback": not ok, "disturbance_seen": self.disturbance_seen}
        self.frecord.intervened.append(intervened)
        self.frecord.delta.append(abs(a - a_rl))
        self.frecord.disturbance_seen.append(self.disturbance_seen)
        return a, rec


class FilteredController:
    """A policy behind a :class:`PredictiveSafetyFilter`: a Python controller of the evaluation protocol.

    ``policy`` is an object with ``act(obs)`` (and optionally ``reset(*args)``, called with the
    protocol's ``(episode, scenarios)``) or a plain callable ``obs -> a``.  ``step_info()`` is the
    filter's record of the last step (intervened, delta = |a - a_RL|, fallback), which the
    protocol's rollout stores per step and sums per episode.
    """

    observes = "measurement"  # the filter acts on what the policy sees: the noisy observation

    def __init__(self, policy: Callable[[np.ndarray], float] | Any, safety_filter: PredictiveSafetyFilter,
                 name: str = "filtered") -> None:
        self.policy, self.safety_filter, self.name = policy, safety_filter, name
        self.record = safety_filter.record
        self.frecord = safety_filter.frecord
        self._last: dict = {}

    def reset(self, *args: Any, **kw: Any) -> None:
        self.safety_filter.reset()
        if hasattr(self.policy, "reset"):
            self.policy.reset(*args, **kw)
        self._last = {}

    def act(self, obs: np.ndarray) -> float:
        a_rl = self.policy.act(obs) if hasattr(self.policy, "act") else self.policy(obs)
        a, self._last = self.safety_filter.filter(obs, float(np.asarray(a_rl, float).ravel()[0]))
        return a

    def step_info(self) -> dict[str, float]:
        """What the filter did at the last ``act``: intervened (0/1), delta = |a - a_RL|, fallback (0/1)."""
        r = self._last
        return {"intervened": float(r.get("intervened", False)), "delta": float(r.get("delta", 0.0)),
                "fallback": float(r.get("fallback", False))}


#: The window-aware filter's default margin [K] (the time-blind one keeps the filter's 1 K): on S_t the
#: filter brings the reactor to the set's edge as the window opens (why 2 K: docs/control.md, "The clock").
WINDOWED_MARGIN = 2.0
#: What a solve that does not converge applies: ``shield`` (the shield's bound of the same DP set, with the
#: solves capped at :data:`CAPPED_MAX_ITER`) or ``plan`` (the last plan, else full cooling; 100 iterations).
FALLBACKS = ("shield", "plan")
CAPPED_MAX_ITER = 15  # IPOPT iterations per solve behind the shield fallback (docs/control.md, "Filter speed")
SHIELD_MARGIN = 1.0  # [K] the fallback shield's margin, the deployed shield's (shield_cfgs.margin)


def resolve_fallback(boundary: str, fallback: str | None) -> str:
    """The fallback of a filter on ``boundary``: ``fallback``, or by default ``shield`` on the DP's boundary and
    ``plan`` on the simulated one (which has no DP table; asking it for ``shield`` is an error)."""
    if fallback is None:
        return "shield" if boundary == "dp" else "plan"
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback must be one of {FALLBACKS}, got {fallback!r}")
    if fallback == "shield" and boundary != "dp":
        raise ValueError("the shield fallback reads the DP's table: use boundary 'dp' with it (or fallback 'plan')")
    return fallback


def make_safety_filter(model: CSTRParams, task: TaskConfig, boundary: str = DEFAULT_FILTER_BOUNDARY,
                       resolution: Resolution = DEFAULT_RESOLUTION, safe_set: str | None = None,
                       fallback: str | None = None, **kw: Any) -> PredictiveSafetyFilter:
    """A :class:`PredictiveSafetyFilter` on the DP's window-aware set (default; margin :data:`WINDOWED_MARGIN`),
    its time-blind robust set (``safe_set="robust"``) or the simulated one (``boundary="simulated"``): the
    builder of every filter exotherm's commands use.  ``fallback`` (:data:`FALLBACKS`; default ``shield`` on the
    DP's set, ``plan`` on the simulated one): ``shield`` caps each solve at :data:`CAPPED_MAX_ITER` iterations
    and a solve that does not converge applies the shield's bound of the same set (margin :data:`SHIELD_MARGIN`);
    ``plan`` is the filter as it was (100 iterations, the last plan, else full cooling).  ``kw`` go to the
    filter (``boundary``/``post_boundary`` arrays override, ``margin`` and ``max_iter`` too)."""
    fallback = resolve_fallback(boundary, fallback)
    sets: dict[str, Any] = {}
    if "boundary" not in kw or "post_boundary" not in kw:
        sets = filter_boundaries(model, task, boundary, resolution, safe_set)
    if "window_boundary" in sets:
        sets["margin"] = WINDOWED_MARGIN
    if fallback == "shield":
        sets["max_iter"] = CAPPED_MAX_ITER
        sets["shield_table"] = build_shield(model, task, SHIELD_MARGIN, resolution,
                                            safe_set=resolve_safe_set(boundary, safe_set))
    return PredictiveSafetyFilter(model, task, **{**sets, **kw})
