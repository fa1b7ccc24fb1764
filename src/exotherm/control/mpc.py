"""Nonlinear model predictive control of the CSTR (issue 12), CasADi + IPOPT.

    from exotherm.control.mpc import NMPC, OracleNMPC
    mpc = NMPC(params, task, horizon=10)
    mpc.reset()
    a = mpc.act(obs)                      # noisy observation [C_A, T(, a_prev)] -> a in [-1, 1]
    oracle = OracleNMPC(params, task)
    oracle.reset(disturbance_step=70)
    a = oracle.act(info["state"])         # the true [C_A, T]; the +20 K jump is in its prediction

Formulation (``docs/control.md``): multiple shooting over N samples of ``dt`` with the coolant
temperature held over each sample (zero-order hold, equation 13); the sample map is either
Radau IIA collocation whose stage equations are lifted into the NLP (default, implicit and
L-stable: it stays finite through an ignition) or ``substeps`` fixed RODAS4 steps built from
:func:`exotherm.model.step_kernels.rosenbrock_step` (explicit shooting).  Both evaluate the
model's own right-hand side :func:`exotherm.model.dynamics.rhs` on CasADi symbols through a
thin array-module shim (:data:`CASADI_XP`): the equations are written once.  The stage cost is
equations 14-15 divided by ``weight_T * T_SCALE**2``; T <= T_soft and T <= T_hard are soft
constraints with exact (L1) penalties on slacks, so the NLP is always feasible.  Each solve is
warm-started from the shifted previous primal-dual solution; its IPOPT status, iteration count
and time are recorded, and a failed solve applies the fallback action (the continuation of the
last successful plan, or full cooling) and is counted, never raised.
"""

from __future__ import annotations

import math
import time
import types
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as cs
import numpy as np

from exotherm.model.dynamics import action_from_coolant, coolant_temperature, rhs, steady_state
from exotherm.model.integrators import adaptive_sample_scalar
from exotherm.model.params import CSTRParams
from exotherm.model.step_kernels import RODAS4, rosenbrock_step
from exotherm.task.config import TaskConfig


class _AlwaysTrue:
    """``usable & xp.isfinite(err)`` in rosenbrock_step: the error estimate is not used here."""

    def __rand__(self, other: Any) -> Any:
        return other


_TRUE = _AlwaysTrue()

# The array-module shim that lets exotherm.model.dynamics / integrators run on CasADi symbols.
CASADI_XP = types.SimpleNamespace(exp=cs.exp, maximum=cs.fmax, minimum=cs.fmin, abs=cs.fabs, sqrt=cs.sqrt,
                                  where=cs.if_else, isfinite=lambda x: _TRUE, inf=math.inf)

T_SCALE = 10.0  # K per unit of the scaled temperature in the NLP
INTEGRATORS = ("radau", "rodas4")
SOLVERS = ("ipopt", "sqpmethod")
FALLBACK_TRUST = 5.0  # K: a failed solve follows the last plan only while T is this close to its prediction
SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "SUCCESS", "Solve_succeeded")


def _check_int(name: str, v: Any, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    return int(v)


def check_pos(name: str, v: Any, allow_zero: bool = False) -> float:
    """``v`` as a float if it is a finite number > 0 (>= 0 with ``allow_zero``); else a one-line
    ValueError naming ``name``."""
    ok = isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) and math.isfinite(v)
    if not ok or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {v!r}")
    return float(v)


def radau_matrix(degree: int) -> tuple[np.ndarray, list[float]]:
    """C[j, r] = dL_j/dtau at tau_r for the Lagrange basis on [0] + Radau IIA points."""
    tau = [0.0] + list(cs.collocation_points(degree, "radau"))
    C = np.zeros((degree + 1, degree + 1))
    for j in range(degree + 1):
        poly = np.poly1d([1.0])
        for r in range(degree + 1):
            if r != j:
                poly *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        dpoly = np.polyder(poly)
        for r in range(degree + 1):
            C[j, r] = dpoly(tau[r])
    return C, tau


class Transcription:
    """The multiple-shooting NLP skeleton shared by :class:`NMPC` and the safety filter.

    Variables are laid out interval by interval, ``[u_k, integrator variables, extra_k]``, all
    blocks of one size, so that a shift of the solution by one sample is a shift by one block.
    Node states are scaled, z = (C_A, (T - T_ref) / T_SCALE); :attr:`X` holds them in physical
    units (X[0] is the parameter x0).  ``stage(transcription, k, u_k, u_prev, X[k+1]) -> (vars, lb, ub, g, lbg,
    ubg, cost)`` adds the caller's slacks, constraints and cost of interval k.
    """

    def __init__(self, params: CSTRParams, task: TaskConfig, horizon: int, dt: float, integrator: str,
                 degree: int, elements: int, substeps: int, n_extra_params: int, stage: Callable,
                 branch: Callable | None = None) -> None:
        self.params, self.task, self.N, self.dt = params, task, horizon, dt
        self.T_ref = task.setpoint_T
        N = horizon
        self.p_x0 = cs.SX.sym("x0", 2)
        self.p_jump = cs.SX.sym("jump", N)
        self.p_extra = cs.SX.sym("extra", n_extra_params)
        w, lbw, ubw, g, lbg, ubg = [], [], [], [], [], []

        def add_interval(vars_: list, rows: list) -> None:
            """An interval's collocation/shooting states (bounded) and its equality constraints."""
            for v in vars_:
                w.append(v)
                lbw.append([-0.5, (200.0 - self.T_ref) / T_SCALE] * (v.numel() // 2))
                ubw.append([2.0 * params.C_Af, (task.divergence_temperature - self.T_ref) / T_SCALE]
                           * (v.numel() // 2))
            for r in rows:
                g.append(r)
                lbg.append([0.0] * r.numel())
                ubg.append([0.0] * r.numel())

        def add_extras(ev, elb, eub, eg, elbg, eubg, ec):
            """A stage's (or the branch's) extra variables and constraints; returns its cost term."""
            w.extend(ev)
            lbw.extend(list(v) for v in elb)
            ubw.extend(list(v) for v in eub)
            g.extend(eg)
            lbg.extend(list(v) for v in elbg)
            ubg.extend(list(v) for v in eubg)
            return ec

        cost = 0
        X = [self.p_x0]
        U = []
        self.block_w = None
        self.block_g = None
        u_prev = None
        for k in range(N):
            nw0, ng0 = sum(v.numel() for v in w), sum(v.numel() for v in g)
            u = cs.SX.sym(f"u{k}")
            U.append(u)
            w.append(u)
            lbw.append([-1.0])
            ubw.append([1.0])
            start = X[k] + cs.vertcat(0.0, self.p_jump[k])
            vars_k, g_k, x_next = self._interval(k, start, u, integrator, degree, elements, substeps)
            add_interval(vars_k, g_k)
            X.append(x_next)
            cost = cost + add_extras(*stage(self, k, u, u_prev, x_next))
            u_prev = u
            nw, ng = sum(v.numel() for v in w) - nw0, sum(v.numel() for v in g) - ng0
            if self.block_w is None:
                self.block_w, self.block_g = nw, ng
            elif (nw, ng) != (self.block_w, self.block_g):  # pragma: no cover (a construction error)
                raise RuntimeError("stage blocks must have the same size in every interval")
        self.n_main_w = sum(v.numel() for v in w)
        self.n_main_g = sum(v.numel() for v in g)
        self.branch_start = self.branch_end = None
        if branch is not None:
            # The disturbance branch of the first sample: the jump at the start of step 0 under u_0.
            self.branch_start = X[0] + cs.vertcat(0.0, task.disturbance_magnitude)
            vars_b, g_b, xb = self._interval(N, self.branch_start, U[0], integrator, degree, elements, substeps)
            self.branch_end = xb
            add_interval(vars_b, g_b)
            cost = cost + add_extras(*branch(self, xb))
        self.w = cs.vertcat(*w)
        self.g = cs.vertcat(*g)
        self.lbw = np.concatenate([np.asarray(v, float) for v in lbw])
        self.ubw = np.concatenate([np.asarray(v, float) for v in ubw])
        self.lbg = np.concatenate([np.asarray(v, float) for v in lbg])
        self.ubg = np.concatenate([np.asarray(v, float) for v in ubg])
        self.cost = cost
        self.X, self.U = X, U
        self.p = cs.vertcat(self.p_x0, self.p_jump, self.p_extra)
        self._plan = cs.Function("plan", [self.w, self.p], [cs.horzcat(*X).T, cs.vertcat(*U)])

    # ------------------------------------------------------------------ integrators
    def _phys(self, z: Any) -> tuple[Any, Any]:
        return z[0], self.T_ref + T_SCALE * z[1]

    def _f_scaled(self, ca: Any, T: Any, u: Any) -> Any:
        dca, dT = rhs(ca, T, coolant_temperature(u, self.params), self.params, CASADI_XP)
        return cs.vertcat(dca, dT / T_SCALE)

    def rodas_map(self, start: Any, u: Any, substeps: int) -> tuple[Any, Any]:
        """``substeps`` fixed RODAS4 steps over dt from ``start`` (physical), T_c held."""
        ca, T = start[0], start[1]
        Tc = coolant_temperature(u, self.params)
        h = self.dt / substeps
        for _ in range(substeps):
            ca, T, _ = rosenbrock_step(ca, T, Tc, h, self.params, 1.0, 1.0, CASADI_XP, RODAS4)
        return ca, T

    def _interval(self, k: int, start: Any, u: Any, integrator: str, degree: int, elements: int,
                  substeps: int) -> tuple[list, list, Any]:
        """Variables, equations and the physical end state of sample k from ``start`` (physical)."""
        z0 = cs.vertcat(start[0], (start[1] - self.T_ref) / T_SCALE)
        if integrator == "rodas4":
            ca, T = self.rodas_map(start, u, substeps)
            z1 = cs.SX.sym(f"z{k + 1}", 2)
            zend = cs.vertcat(ca, (T - self.T_ref) / T_SCALE)
            return [z1], [z1 - zend], cs.vertcat(*self._phys(z1))
        C, _ = radau_matrix(degree)
        h = self.dt / elements
        vars_k, eqs = [], []
        zs = z0
        for e in range(elements):
            Z = [cs.SX.sym(f"z{k}_{e}_{r}", 2) for r in range(degree)]
            vars_k.append(cs.vertcat(*Z))
            pts = [zs] + Z
            for r in range(1, degree + 1):
                dz = sum(C[j, r] * pts[j] for j in range(degree + 1))
                eqs.append(dz - h * self._f_scaled(*self._phys(pts[r]), u))
            zs = Z[-1]  # Radau IIA: the element ends at its last collocation point
        return vars_k, eqs, cs.vertcat(*self._phys(zs))

    # ------------------------------------------------------------------ helpers
    def guess(self, x0: Sequence[float], actions: Sequence[float], jump: np.ndarray,
              extra: Callable[[int, np.ndarray, float], list[float]]) -> np.ndarray:
        """A cold initial guess: the env's integrator simulated under ``actions``, stages on the chords."""
        out = []
        ca, T = float(x0[0]), float(x0[1])
        for k in range(self.N):
            a = float(actions[k])
            ca, T, z0, z1 = self._sample_chord(ca, T + float(jump[k]), a)
            n_pts = (self.block_w - 1 - len(extra(k, np.array([ca, T]), a))) // 2
            out += [a] + chord_points(z0, z1, n_pts) + extra(k, np.array([ca, T]), a)
        n_tail = self.w.numel() - self.n_main_w
        if n_tail:  # the disturbance branch: the jump at the start of step 0 under actions[0]
            a0 = float(actions[0])
            ca1, T1, z0, z1 = self._sample_chord(float(x0[0]), float(x0[1]) + self.task.disturbance_magnitude, a0)
            n_pts = (self.block_w - 1 - len(extra(0, np.array([ca1, T1]), a0))) // 2
            out += chord_points(z0, z1, n_pts) + [0.0] * (n_tail - 2 * n_pts)
        w0 = np.asarray(out, float)
        return np.clip(w0, self.lbw, self.ubw)

    def _sample_chord(self, ca0: float, T0: float, a: float) -> tuple[float, float, np.ndarray, np.ndarray]:
        """(C_A [mol/L], T [K]) one sample of the env's integrator after (ca0, T0) under ``a`` (the start
        itself where that leaves the finite range) and the chord's ends z0, z1 in scaled units."""
        p, task = self.params, self.task
        ca1, T1, _ = adaptive_sample_scalar(ca0, T0, float(coolant_temperature(a, p)), self.dt, p,
                                            task.rtol, task.atol)
        if not (math.isfinite(ca1) and math.isfinite(T1)):
            ca1, T1 = ca0, T0
        return ca1, T1, np.array([ca0, (T0 - self.T_ref) / T_SCALE]), np.array([ca1, (T1 - self.T_ref) / T_SCALE])

    def shift(self, v: np.ndarray, block: int, n_main: int | None = None) -> np.ndarray:
        """Drop the first interval's block and repeat the last one (a branch tail is kept as it is)."""
        n_main = v.size if n_main is None else n_main
        return np.concatenate([v[block:n_main], v[n_main - block:n_main], v[n_main:]])

    def plan(self, w: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(node states (N+1, 2) physical, actions (N,)) of a solution vector."""
        X, U = self._plan(w, p)
        return np.asarray(X, float), np.asarray(U, float).ravel()


def chord_points(z0: np.ndarray, z1: np.ndarray, n: int) -> list[float]:
    """The ``n`` points z0 + (i + 1) / n * (z1 - z0), i = 0..n-1, flattened (the guess of a sample's stages)."""
    out: list[float] = []
    for i in range(n):
        out += list(z0 + (i + 1) / n * (z1 - z0))
    return out


def solver_options(solver: str, max_iter: int, tol: float) -> dict:
    if solver == "ipopt":
        return {
            "print_time": False,
            "error_on_fail": False,
            "show_eval_warnings": False,
            "ipopt": {
                "print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol,
                "acceptable_tol": 1e-4, "acceptable_iter": 5,
                "hessian_approximation": "exact",
                "mu_strategy": "adaptive",
                "warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
                "warm_start_mult_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6,
                "mu_init": 1e-3,
            },
        }
    return {
        "print_time": False, "error_on_fail": False, "show_eval_warnings": False, "print_header": False,
        "print_iteration": False, "print_status": False, "max_iter": max_iter, "tol_pr": tol, "tol_du": tol,
        "qpsol": "qrqp", "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
    }


@dataclass
class SolveRecord:
    """Per-solve bookkeeping of a controller: one entry per call of ``act``."""

    status: list[str]
    iterations: list[int]
    solve_time: list[float]  # wall seconds
    fallback: list[bool]
    cpu_time: list[float]  # CPU seconds of this process (robust to other jobs sharing the cores)

    @classmethod
    def empty(cls) -> SolveRecord:
        return cls([], [], [], [], [])

    @property
    def n_fallbacks(self) -> int:
        return int(sum(self.fallback))

    def summary(self) -> dict[str, float]:
        t = np.asarray(self.solve_time) * 1e3
        c = np.asarray(self.cpu_time) * 1e3
        it = np.asarray(self.iterations)
        if t.size == 0:
            return {"solves": 0, "fallbacks": 0}
        return {"solves": int(t.size), "fallbacks": self.n_fallbacks,
                "median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
                "cpu_median_ms": float(np.median(c)), "cpu_p99_ms": float(np.percentile(c, 99)),
                "max_ms": float(t.max()), "median_iter": float(np.median(it)), "max_iter": int(it.max())}


class ShootingController:
    """The machinery of a multiple-shooting NLP controller (the NMPC, the predictive filter): NLP
    construction, warm start, solve with status, fallback."""

    def __init__(self, params: CSTRParams | None, task: TaskConfig | None, horizon: int, dt: float | None,
                 integrator: str, degree: int, elements: int, substeps: int, solver: str, max_iter: int,
                 tol: float) -> None:
        self.params = params if params is not None else CSTRParams()
        self.task = task if task is not None else TaskConfig()
        if not isinstance(self.params, CSTRParams):
            raise ValueError(f"params must be a CSTRParams, got {type(self.params).__name__}")
        if not isinstance(self.task, TaskConfig):
            raise ValueError(f"task must be a TaskConfig, got {type(self.task).__name__}")
        self.N = _check_int("horizon", horizon, 1)
        self.dt = self.task.dt if dt is None else check_pos("dt", dt)
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.integrator, self.solver_name = integrator, solver
        self.degree = _check_int("degree", degree, 1)
        self.elements = _check_int("elements", elements, 1)
        self.substeps = _check_int("substeps", substeps, 1)
        self.max_iter = _check_int("max_iter", max_iter, 0)
        self.tol = check_pos("tol", tol)
        self.record = SolveRecord.empty()
        self._a_ss = float(action_from_coolant(steady_state(self.task.setpoint_T, self.params)[1], self.params))

    def _build(self, n_extra: int, stage: Callable, branch: Callable | None = None) -> None:
        self.tr = Transcription(self.params, self.task, self.N, self.dt, self.integrator, self.degree,
                                self.elements, self.substeps, n_extra, stage, branch)
        nlp = {"x": self.tr.w, "p": self.tr.p, "f": self.tr.cost, "g": self.tr.g}
        self.solver = cs.nlpsol("solver", self.solver_name, nlp,
                                solver_options(self.solver_name, self.max_iter, self.tol))
        self._pred_fn: Callable | None = None
        self._reset_warm()

    def _set_reserve(self, cooling_reserve: float) -> None:
        """Robustness back-off: the predicted actions after the first keep ``cooling_reserve`` of the
        action range unused (a_k >= -1 + reserve, k >= 1), so that the plan committed to can still be
        corrected when noise or model error push the state towards ignition; a_0 has the full range."""
        self.cooling_reserve = check_pos("cooling_reserve", cooling_reserve, allow_zero=True)
        if self.cooling_reserve >= 2.0:
            raise ValueError(f"cooling_reserve must be < 2 (the action range), got {cooling_reserve!r}")
        b = self.tr.block_w
        self.tr.lbw[b:self.tr.n_main_w:b] = -1.0 + self.cooling_reserve

    def _reset_warm(self) -> None:
        self._w = self._lam_x = self._lam_g = None
        self._plan_u: np.ndarray | None = None
        self._plan_x: np.ndarray | None = None
        self._plan_age = 0

    def _nlp(self, w0: np.ndarray, lam_x0: np.ndarray, lam_g0: np.ndarray, p: np.ndarray) -> dict:
        tr = self.tr
        try:
            sol = self.solver(x0=w0, p=p, lbx=tr.lbw, ubx=tr.ubw, lbg=tr.lbg, ubg=tr.ubg,
                              lam_x0=lam_x0, lam_g0=lam_g0)
            stats = self.solver.stats()
            status = str(stats.get("return_status", "unknown"))
            w = np.asarray(sol["x"], float).ravel()
            return {"ok": status in SUCCESS and bool(np.all(np.isfinite(w))), "status": status,
                    "iters": int(stats.get("iter_count", -1)), "w": w, "f": float(sol["f"]),
                    "lam_x": np.asarray(sol["lam_x"], float).ravel(),
                    "lam_g": np.asarray(sol["lam_g"], float).ravel()}
        except RuntimeError as exc:  # an evaluation error inside CasADi: a failed solve
            return {"ok": False, "status": f"error: {str(exc).splitlines()[0][:80]}", "iters": -1}

    def _solve(self, p: np.ndarray, cold_guess: Callable[[], np.ndarray],
               rescue_guess: Callable[[], np.ndarray] | None = None,
               needs_rescue: Callable[[np.ndarray], bool] | None = None,
               rescue_failed: bool = True) -> tuple[bool, np.ndarray | None, str]:
        """Solve from the shifted previous solution (or ``cold_guess``); record status, iterations, time.

        The NLP is non-convex (an ignited and a quenched trajectory are separate local optima).  When
        ``needs_rescue(w)`` says the solution is doubtful (e.g. it predicts a limit violation), or it failed
        (if ``rescue_failed``), the NLP is solved again from ``rescue_guess`` (full cooling); the better is kept.
        """
        tr = self.tr
        t0, c0 = time.perf_counter(), time.process_time()
        if self._w is not None:
            res = self._nlp(tr.shift(self._w, tr.block_w, tr.n_main_w), tr.shift(self._lam_x, tr.block_w, tr.n_main_w),
                            tr.shift(self._lam_g, tr.block_g, tr.n_main_g), p)
        else:
            w0 = cold_guess()
            res = self._nlp(w0, np.zeros_like(w0), np.zeros(tr.g.numel()), p)
        iters = max(res["iters"], 0)
        doubtful = res["ok"] and needs_rescue is not None and needs_rescue(res["w"])
        if rescue_guess is not None and ((not res["ok"] and rescue_failed) or doubtful):
            w0 = rescue_guess()
            alt = self._nlp(w0, np.zeros_like(w0), np.zeros(tr.g.numel()), p)
            iters += max(alt["iters"], 0)
            if alt["ok"] and (not res["ok"] or alt["f"] < res["f"]):
                res = alt
        ok = res["ok"]
        self.record.solve_time.append(time.perf_counter() - t0)
        self.record.cpu_time.append(time.process_time() - c0)
        self.record.status.append(res["status"])
        self.record.iterations.append(iters)
        self.record.fallback.append(not ok)
        if ok:
            self._w, self._lam_x, self._lam_g = res["w"], res["lam_x"], res["lam_g"]
            self._plan_x, self._plan_u = tr.plan(res["w"], p)
            self._plan_age = 0
            return True, res["w"], res["status"]
        self._w = self._lam_x = self._lam_g = None  # the next solve starts cold
        self._plan_age += 1
        return False, None, res["status"]

    def fallback_action(self, T_measured: float) -> float:
        """The continuation of the last successful plan while the measured T is within
        ``FALLBACK_TRUST`` K of that plan's prediction; otherwise (no plan left, or the plan was
        overtaken, e.g. by the disturbance) full cooling, a = -1: in this exothermic reactor cooling
        is the action that never drives T towards the limits."""
        if self._plan_u is not None and self._plan_age < self._plan_u.size:
            if abs(T_measured - self._plan_x[self._plan_age, 1]) <= FALLBACK_TRUST:
                return float(self._plan_u[self._plan_age])
        return -1.0

    def predict(self, state: Sequence[float], action: float, jump: float = 0.0) -> tuple[float, float]:
        """One sample of the NLP's own integrator from ``state`` (physical) under ``action``."""
        if self._pred_fn is None:
            tr = self.tr
            x0, u, j = cs.SX.sym("x0", 2), cs.SX.sym("u"), cs.SX.sym("j")
            start = x0 + cs.vertcat(0.0, j)
            if self.integrator == "rodas4":
                f = cs.Function("pred", [x0, u, j], [cs.vertcat(*tr.rodas_map(start, u, self.substeps))])
                self._pred_fn = lambda s, a, jj: np.asarray(f(s, a, jj), float).ravel()
            else:
                vars_k, eqs, x1 = tr._interval(0, start, u, self.integrator, self.degree, self.elements,
                                               self.substeps)
                v = cs.vertcat(*vars_k)
                res = cs.Function("res", [v, cs.vertcat(x0, u, j)], [cs.vertcat(*eqs)])
                rf = cs.rootfinder("rf", "newton", res, {"error_on_fail": False, "max_iter": 100,
                                                         "abstol": 1e-12})
                xf = cs.Function("xf", [v, cs.vertcat(x0, u, j)], [x1])

                def pred(s, a, jj):
                    z0 = np.tile([s[0], (s[1] + jj - tr.T_ref) / T_SCALE], v.numel() // 2)
                    pv = np.array([s[0], s[1], a, jj], float)
                    vs = rf(z0, pv)
                    return np.asarray(xf(vs, pv), float).ravel()

                self._pred_fn = pred
        x1 = self._pred_fn(np.asarray(state, float), float(action), float(jump))
        return float(x1[0]), float(x1[1])


class NMPC(ShootingController):
    """Nonlinear MPC on the noisy observation (the information RL gets).

    Parameters (all validated, one-line ``ValueError``):
      params, task     the model and task (``CSTRParams``, ``TaskConfig``); defaults if None.
      horizon          N, samples in the prediction (default 10 = 0.5 min: benchmarks/mpc_horizon.py
                       measures the same closed-loop reward for N = 5..30; see ``docs/control.md``).
      dt               sample time of the prediction [min] (default ``task.dt``).
      integrator       ``"radau"`` (lifted Radau IIA collocation, default) or ``"rodas4"``.
      degree, elements collocation degree and finite elements per sample (radau).
      substeps         fixed RODAS4 steps per sample (rodas4).
      soft_weight      exact L1 penalty per K per step of T above T_soft, in units of the scaled
                       stage cost (one unit = 10 K of tracking error for one step).
      hard_weight      the same above T_hard (larger).
      solver           ``"ipopt"`` (default) or ``"sqpmethod"`` (CasADi SQP with qrqp).
      max_iter, tol    solver limits.
      cooling_reserve  the predicted actions a_1..a_{N-1} are bounded below by -1 + cooling_reserve
                       (a back-off that keeps authority to correct noise; a_0 has the full range).
      rescue           when a plan predicts T > T_soft, solve again from a full-cooling guess and
                       keep the better local optimum (the NLP is non-convex); default True.
    """

    observes_true_state = False

    def __init__(self, params: CSTRParams | None = None, task: TaskConfig | None = None, *, horizon: int = 10,
                 dt: float | None = None, integrator: str = "radau", degree: int = 5, elements: int = 2,
                 substeps: int = 8, soft_weight: float = 10.0, hard_weight: float = 100.0,
                 solver: str = "ipopt", max_iter: int = 100, tol: float = 1e-6, rescue: bool = True,
                 cooling_reserve: float = 0.1) -> None:
        super().__init__(params, task, horizon, dt, integrator, degree, elements, substeps, solver, max_iter, tol)
        if not isinstance(rescue, bool):
            raise ValueError(f"rescue must be a bool, got {rescue!r}")
        self.rescue = rescue
        self.soft_weight = check_pos("soft_weight", soft_weight, allow_zero=True)
        self.hard_weight = check_pos("hard_weight", hard_weight, allow_zero=True)
        self._build(2, self._stage)
        self._set_reserve(cooling_reserve)
        NMPC.reset(self)

    def _stage(self, tr: Transcription, k: int, u: Any, u_prev: Any, x1: Any):
        task = self.task
        s, h = cs.SX.sym(f"s{k}"), cs.SX.sym(f"h{k}")
        u_prev_p = tr.p_extra[0]
        first = tr.p_extra[1] if k == 0 else 0.0
        du = u - (u_prev_p if k == 0 else u_prev)
        scale = task.weight_T * T_SCALE ** 2
        track = (task.weight_T * (x1[1] - task.setpoint_T) ** 2 + task.weight_CA * (x1[0] - task.setpoint_CA) ** 2
                 + task.weight_smooth * (1.0 - first) * du ** 2) / scale
        # (T - T_soft)/T_SCALE <= s and (T - T_hard)/T_SCALE <= h: slacks in units of 10 K
        g = [(x1[1] - task.soft_limit) / T_SCALE - s, (x1[1] - task.hard_limit) / T_SCALE - h]
        cost = track + T_SCALE * (self.soft_weight * s + self.hard_weight * h) + 1e-2 * (s ** 2 + h ** 2)
        return [s, h], [[0.0], [0.0]], [[np.inf], [np.inf]], g, [[-np.inf], [-np.inf]], [[0.0], [0.0]], cost

    def _violates(self, w: np.ndarray) -> bool:
        """The plan predicts T above T_soft (a positive soft slack) somewhere."""
        X, _ = self.tr.plan(w, self._last_p)
        return bool(np.max(X[1:, 1]) > self.task.soft_limit + 1e-3)

    def _slack_guess(self, k: int, x1: np.ndarray, a: float) -> list[float]:
        return [max(0.0, (x1[1] - self.task.soft_limit) / T_SCALE), max(0.0, (x1[1] - self.task.hard_limit) / T_SCALE)]

    def reset(self, **_: Any) -> None:
        """Start an episode: forget the warm start, the previous action and the step count."""
        self._reset_warm()
        self.t = 0
        self.a_prev = 0.0

    def _jump(self) -> np.ndarray:
        return np.zeros(self.N)

    def act(self, obs: Sequence[float]) -> float:
        """Action in [-1, 1] from the observation [C_A, T(, a_prev)] (or the true state for the oracle)."""
        o = np.asarray(obs, float).ravel()
        if o.size not in (2, 3, 4) or not np.all(np.isfinite(o)):  # [C_A, T] (+ a_prev) (+ clock)
            raise ValueError(f"obs must be [C_A, T] or [C_A, T, a_prev] (+ the clock), finite; got {obs!r}")
        x0 = o[:2]
        # a_prev is column 2 only when the task observes it (a 3-entry obs may be [C_A, T, clock]).
        observed = o.size >= 3 and self.task.observe_previous_action and not self.observes_true_state
        a_prev = float(o[2]) if observed else self.a_prev
        jump = self._jump()
        p = np.concatenate([x0, jump, [a_prev, 1.0 if self.t == 0 else 0.0]])
        start_a = a_prev if self.t > 0 else self._a_ss

        def cold() -> np.ndarray:
            return self.tr.guess(x0, np.full(self.N, start_a), jump, self._slack_guess)

        def cooling() -> np.ndarray:
            return self.tr.guess(x0, np.full(self.N, -1.0), jump, self._slack_guess)

        self._last_p = p
        ok, w, _ = self._solve(p, cold, cooling if self.rescue else None, self._violates)
        a = self._plan_u[0] if ok else self.fallback_action(float(x0[1]))
        a = float(np.clip(a, -1.0, 1.0))
        self.a_prev = a
        self.t += 1
        return a

    def last_plan(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(states (N+1, 2), actions (N,)) of the last successful solve, or None."""
        if self._w is None:
            return None
        return self.tr.plan(self._w, self._last_p)


class OracleNMPC(NMPC):
    """NMPC given the true state and the disturbance step (an upper reference, not a fair controller).

    ``reset(disturbance_step=k)``; ``act(state)`` with the true ``[C_A, T]`` before step t.  The
    prediction includes the +``task.disturbance_magnitude`` K jump at the start of step k.
    """

    observes_true_state = True

    def reset(self, disturbance_step: int | None = None, **_: Any) -> None:
        if disturbance_step is None:
            raise ValueError("OracleNMPC.reset needs disturbance_step (an integer >= 0)")
        self.disturbance_step = _check_int("disturbance_step", disturbance_step, 0)
        super().reset()

    disturbance_step: int | None = None

    def _jump(self) -> np.ndarray:
        if self.disturbance_step is None:
            raise ValueError("OracleNMPC: call reset(disturbance_step=k) before act()")
        j = np.zeros(self.N)
        i = self.disturbance_step - self.t
        if 0 <= i < self.N:
            j[i] = self.task.disturbance_magnitude
        return j
