"""Accuracy and cost of the CSTR integrators against a stiff reference.

    .venv/bin/python benchmarks/integrator_accuracy.py

Prints the table of docs/model.md ("Integration"): for each integrator, the max
error in T and C_A against scipy's Radau (rtol = atol = 1e-10, analytic
Jacobian, T_c held per sample) where T < 400 K and everywhere, and the mean and
max right-hand-side evaluations per sample.

The scenario set and the reference are also used by tests/test_integrators.py
(which imports this file), so the test bounds and the documented numbers come
from the same trajectories:

* open loop: 5 initial states (corners and centre of C_A(0) in [0.6, 1.0] mol/L,
  T(0) in [345, 365] K) x 6 seeded action sequences (constant +1: runaway;
  constant -1: quench; constant at the steady coolant; a random walk; two
  bang-bang sequences switching between -1 and +1 after random dwell times),
  300 steps, with the +20 K disturbance jump at step 50 on every other one.
  Errors are global: each method runs the whole trajectory on its own.
* closed loop ("stabilised"): a proportional controller on T holds the reactor
  near the unstable set point (360 K) through the +20 K jump; errors are per
  sample, each sample starting from the reference state (replaying a
  stabilising action sequence open loop would amplify any difference by
  e^(3.4 t) at the unstable steady state, which measures the plant, not the
  integrator).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

if importlib.util.find_spec("exotherm") is None:  # a checkout without an installed package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from exotherm.model.dynamics import coolant_temperature, jacobian, rhs, steady_state
from exotherm.model.integrators import adaptive_sample
from exotherm.model.params import CSTRParams
from exotherm.model.step_kernels import RODAS3, rk4_sample

DT = 0.05
STEPS = 300
DISTURBANCE_STEP = 50
DISTURBANCE = 20.0
INITIAL_STATES = ((0.6, 345.0), (0.6, 365.0), (1.0, 345.0), (1.0, 365.0), (0.8, 355.0))
ACTION_KINDS = ("const+1", "const-1", "const-steady", "random-walk", "bang-bang-fast", "bang-bang-slow")
REF_TOL = 1e-10


@dataclass(frozen=True)
class OpenLoopSet:
    """Open-loop scenarios: initial states, actions (n, STEPS), disturbance flags, labels."""

    ca0: np.ndarray
    T0: np.ndarray
    actions: np.ndarray
    disturbed: np.ndarray
    labels: tuple[str, ...]


def action_sequence(kind: str, rng: np.random.Generator, p: CSTRParams) -> np.ndarray:
    """A seeded action sequence of STEPS normalised actions."""
    if kind == "const+1":
        return np.ones(STEPS)
    if kind == "const-1":
        return -np.ones(STEPS)
    if kind == "const-steady":
        _, tc = steady_state(360.0, p)
        return np.full(STEPS, 2.0 * (tc - p.Tc_min) / (p.Tc_max - p.Tc_min) - 1.0)
    if kind == "random-walk":
        return np.clip(np.cumsum(0.15 * rng.standard_normal(STEPS)) + rng.uniform(-0.5, 0.5), -1.0, 1.0)
    if kind.startswith("bang-bang"):
        max_dwell = 4 if kind.endswith("fast") else 25
        a = np.empty(STEPS)
        sign, i = rng.choice([-1.0, 1.0]), 0
        while i < STEPS:
            n = int(rng.integers(1, max_dwell + 1))
            a[i:i + n] = sign
            sign, i = -sign, i + n
        return a
    raise ValueError(kind)


def open_loop_set(p: CSTRParams, seed: int = 2024) -> OpenLoopSet:
    rng = np.random.default_rng(seed)
    ca0, T0, acts, dist, labels = [], [], [], [], []
    for k, kind in enumerate(ACTION_KINDS):
        for i, (c, t) in enumerate(INITIAL_STATES):
            ca0.append(c)
            T0.append(t)
            acts.append(action_sequence(kind, rng, p))
            dist.append((i + k) % 2 == 0)
            labels.append(f"{kind} C_A0={c} T0={t}" + (" +20K" if dist[-1] else ""))
    return OpenLoopSet(np.array(ca0), np.array(T0), np.array(acts), np.array(dist), tuple(labels))


def radau_sample(ca: np.ndarray, T: np.ndarray, Tc: np.ndarray, dt: float, p: CSTRParams,
                 tol: float = REF_TOL) -> tuple[np.ndarray, np.ndarray]:
    """The reference: scipy Radau over one sample for n reactors at once.

    The n independent reactors form one 2n-dimensional system with a
    block-diagonal analytic Jacobian (one solver call per sample instead of n).
    """
    from scipy.integrate import solve_ivp

    n = ca.size

    def fun(_t: float, y: np.ndarray) -> np.ndarray:
        dc, dT = rhs(y[:n], y[n:], Tc, p)
        return np.concatenate([dc, dT])

    def jac(_t: float, y: np.ndarray) -> np.ndarray:
        j11, j12, j21, j22 = jacobian(y[:n], y[n:], p)
        J = np.zeros((2 * n, 2 * n))
        i = np.arange(n)
        J[i, i], J[i, n + i], J[n + i, i], J[n + i, n + i] = j11, j12, j21, j22
        return J

    sol = solve_ivp(fun, (0.0, dt), np.concatenate([ca, T]), method="Radau", rtol=tol, atol=tol, jac=jac)
    if not sol.success:
        raise RuntimeError(sol.message)
    y = sol.y[:, -1]
    return y[:n], y[n:]


def _jump(s: OpenLoopSet, k: int) -> np.ndarray:
    return np.where(s.disturbed & (k == DISTURBANCE_STEP), DISTURBANCE, 0.0)


def open_loop_reference(s: OpenLoopSet, p: CSTRParams) -> tuple[np.ndarray, np.ndarray]:
    """Reference states (n, STEPS + 1); the jump is applied to T before sample k (not stored)."""
    ca, T = s.ca0.copy(), s.T0.copy()
    cas, Ts = [ca], [T]
    for k in range(STEPS):
        ca, T = radau_sample(ca, T + _jump(s, k), coolant_temperature(s.actions[:, k], p), DT, p)
        cas.append(ca)
        Ts.append(T)
    return np.stack(cas, 1), np.stack(Ts, 1)


def run_open_loop(s: OpenLoopSet, p: CSTRParams, integrate) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States (n, STEPS + 1) and nfev (n, STEPS) of ``integrate(ca, T, Tc) -> (ca, T, nfev)``."""
    ca, T = s.ca0.copy(), s.T0.copy()
    cas, Ts, nf = [ca], [T], []
    for k in range(STEPS):
        ca, T, n = integrate(ca, T + _jump(s, k), coolant_temperature(s.actions[:, k], p))
        cas.append(np.asarray(ca, float))
        Ts.append(np.asarray(T, float))
        nf.append(np.broadcast_to(n, ca.shape))
    return np.stack(cas, 1), np.stack(Ts, 1), np.stack(nf, 1)


# -- closed loop ------------------------------------------------------------

KP = 0.08  # proportional gain on T [1/K] (normalised action per kelvin)


def p_controller(T: np.ndarray, p: CSTRParams) -> np.ndarray:
    _, tc_ss = steady_state(360.0, p)
    a_ss = 2.0 * (tc_ss - p.Tc_min) / (p.Tc_max - p.Tc_min) - 1.0
    return np.clip(a_ss - KP * (T - 360.0), -1.0, 1.0)


def closed_loop_reference(p: CSTRParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample start states (n*STEPS,) x2 (jump applied), T_c, and the reference ends."""
    ca = np.array([c for c, _ in INITIAL_STATES])
    T = np.array([t for _, t in INITIAL_STATES])
    starts_c, starts_t, tcs, ends_c, ends_t = [], [], [], [], []
    for k in range(STEPS):
        T0 = T + (DISTURBANCE if k == DISTURBANCE_STEP else 0.0)
        tc = coolant_temperature(p_controller(T0, p), p)
        ca1, T1 = radau_sample(ca, T0, tc, DT, p)
        starts_c.append(ca)
        starts_t.append(T0)
        tcs.append(tc)
        ends_c.append(ca1)
        ends_t.append(T1)
        ca, T = ca1, T1
    cat = np.concatenate
    return cat(starts_c), cat(starts_t), cat(tcs), cat(ends_c), cat(ends_t)


# -- integrators compared ---------------------------------------------------

def rk4(substeps: int, p: CSTRParams):
    def f(ca, T, Tc):
        with np.errstate(all="ignore"):
            ca1, T1 = rk4_sample(ca, T, Tc, DT, p, substeps)
        return ca1, T1, 4 * substeps
    return f


def rodas(p: CSTRParams, rtol: float, atol: float, tableau=None):
    kw = {} if tableau is None else {"tableau": tableau}

    def f(ca, T, Tc):
        return adaptive_sample(ca, T, Tc, DT, p, rtol, atol, **kw)
    return f


# Dormand-Prince 5(4) (Dormand & Prince 1980), for comparison only.
_DP_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_DP_A = ((), (1 / 5,), (3 / 40, 9 / 40), (44 / 45, -56 / 15, 32 / 9),
         (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
         (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
         (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84))
_DP_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)


def dopri5(p: CSTRParams, rtol: float, atol: float, max_attempts: int = 20000):
    """Vectorized Dormand-Prince 5(4) with the same controller constants (FSAL not exploited)."""
    def f(ca, T, Tc):
        y_c, y_t, tc = np.array(ca, float), np.array(T, float), np.asarray(Tc, float)
        n = y_c.size
        t, h, nfev = np.zeros(n), np.full(n, DT), np.zeros(n, int)
        idx = np.arange(n)
        for _ in range(max_attempts):
            if idx.size == 0:
                break
            c0, t0, tci = y_c[idx], y_t[idx], tc[idx]
            rem = DT - t[idx]
            last = h[idx] >= rem
            hs = np.where(last, rem, h[idx])
            kc, kt = [], []
            with np.errstate(all="ignore"):
                for i in range(7):
                    yc = c0 + hs * sum(a * k for a, k in zip(_DP_A[i], kc, strict=False))
                    yt = t0 + hs * sum(a * k for a, k in zip(_DP_A[i], kt, strict=False))
                    dc, dT = rhs(yc, yt, tci, p)
                    kc.append(dc)
                    kt.append(dT)
                ec = hs * sum(e * k for e, k in zip(_DP_E, kc, strict=True))
                et = hs * sum(e * k for e, k in zip(_DP_E, kt, strict=True))
                err = np.sqrt(0.5 * ((ec / (atol + rtol * np.maximum(abs(c0), abs(yc)))) ** 2
                                     + (et / (atol + rtol * np.maximum(abs(t0), abs(yt)))) ** 2))
            err = np.where(np.isfinite(err), err, np.inf)
            nfev[idx] += 6
            acc = err <= 1.0
            fac = np.clip(0.9 * np.maximum(err, 1e-10) ** -0.2, 0.2, 6.0)
            fac = np.where(acc, fac, np.minimum(fac, 1.0))
            y_c[idx] = np.where(acc, yc, c0)
            y_t[idx] = np.where(acc, yt, t0)
            t[idx] = np.where(acc, np.where(last, DT, t[idx] + hs), t[idx])
            h[idx] = hs * fac
            idx = idx[~(acc & last)]
        y_c[idx] = np.nan
        y_t[idx] = np.nan
        return y_c, y_t, nfev
    return f


# -- error summary ----------------------------------------------------------

def errors(ca, T, ref_ca, ref_T, T_mask_ref) -> dict[str, float]:
    """Max |error| in T and C_A where the reference T < 400 K and everywhere (inf if non-finite)."""
    bad = ~(np.isfinite(ca) & np.isfinite(T))
    with np.errstate(invalid="ignore"):
        eT = np.where(bad, np.inf, np.abs(T - ref_T))
        ec = np.where(bad, np.inf, np.abs(ca - ref_ca))
    low = T_mask_ref < 400.0
    return {"T_low": float(eT[low].max(initial=0.0)), "CA_low": float(ec[low].max(initial=0.0)),
            "T_all": float(eT.max()), "CA_all": float(ec.max()), "nonfinite": int(bad.sum())}


def regulated_mask(T_start: np.ndarray) -> np.ndarray:
    """Closed-loop samples in regulated operation: after step 100 and |T - 360 K| < 5 K."""
    k = np.arange(T_start.size) // len(INITIAL_STATES)
    return (k >= 100) & (np.abs(T_start - 360.0) < 5.0)


def measure(f, s: OpenLoopSet, ref: tuple[np.ndarray, np.ndarray], cl: tuple[np.ndarray, ...]) -> dict:
    """Errors and RHS counts of integrator ``f`` on the open-loop and closed-loop sets."""
    ref_c, ref_t = ref
    ca, T, nf = run_open_loop(s, CSTRParams(), f)
    out = errors(ca, T, ref_c, ref_t, ref_t)
    out["nf_mean"], out["nf_max"] = float(nf.mean()), int(nf.max())
    out["nf_hot"] = float(nf[ref_t[:, :-1] > 430.0].mean())
    out["nf_lockstep"] = float(nf.max(axis=0).mean())  # a batch in lockstep pays its slowest member
    c1, T1, nf_cl = f(cl[0], cl[1], cl[2])
    reg = regulated_mask(cl[1])
    with np.errstate(invalid="ignore"):
        out["reg_T"] = float(np.where(np.isfinite(T1[reg]), np.abs(T1[reg] - cl[4][reg]), np.inf).max())
    out["nf_reg"] = float(np.broadcast_to(nf_cl, c1.shape)[reg].mean())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rtol", type=float, default=None, help="adaptive rtol (default: TaskConfig)")
    ap.add_argument("--atol", type=float, default=None, help="adaptive atol (default: TaskConfig)")
    args = ap.parse_args()
    from exotherm.task.config import TaskConfig

    task = TaskConfig()
    rtol = task.rtol if args.rtol is None else args.rtol
    atol = task.atol if args.atol is None else args.atol
    p = CSTRParams()
    s = open_loop_set(p)
    t0 = time.perf_counter()
    ref = open_loop_reference(s, p)
    cl = closed_loop_reference(p)
    print(f"reference: Radau rtol=atol={REF_TOL:g} ({time.perf_counter() - t0:.1f} s); "
          f"{len(s.labels)} open-loop trajectories x {STEPS} steps (T {ref[1].min():.0f}-{ref[1].max():.0f} K), "
          f"{int(regulated_mask(cl[1]).sum())} regulated closed-loop samples")
    methods = [
        (f"RODAS4, rtol=atol={rtol:g} (default)", rodas(p, rtol, atol)),
        ("RODAS4, rtol=atol=3e-7", rodas(p, 3e-7, 3e-7)),
        (f"RODAS3, rtol=atol={rtol:g}", rodas(p, rtol, atol, RODAS3)),
        ("RODAS3, rtol=atol=1e-8", rodas(p, 1e-8, 1e-8, RODAS3)),
        (f"Dormand-Prince 5(4), rtol=atol={rtol:g}", dopri5(p, rtol, atol)),
        ("Dormand-Prince 5(4), rtol=atol=1e-8", dopri5(p, 1e-8, 1e-8)),
        ("RK4, 1 substep (paper)", rk4(1, p)),
        ("RK4, 4 substeps", rk4(4, p)),
        ("RK4, 8 substeps", rk4(8, p)),
    ]
    cols = ("integrator", "T err T<400 [K]", "C_A err T<400", "T err all [K]", "C_A err all", "non-finite",
            "RHS/sample mean (max)", "T>430 K", "lockstep x30", "regulated: T err [K]", "regulated RHS/sample")
    print("| " + " | ".join(cols) + " |")
    print("|" + "|".join("---" for _ in cols) + "|")
    for name, f in methods:
        m = measure(f, s, ref, cl)
        print(f"| {name} | {m['T_low']:.1e} | {m['CA_low']:.1e} | {m['T_all']:.1e} | {m['CA_all']:.1e} "
              f"| {m['nonfinite']} | {m['nf_mean']:.1f} ({m['nf_max']}) | {m['nf_hot']:.1f} "
              f"| {m['nf_lockstep']:.1f} | {m['reg_T']:.1e} | {m['nf_reg']:.1f} |")
    print("errors: max |x - x_Radau| over the open-loop trajectories (global), inf = non-finite states; "
          "RHS/sample: right-hand-side evaluations per sample (RODAS: + 1 analytic Jacobian per 6 or 3); "
          "T>430 K: mean over samples starting above 430 K; lockstep x30: mean over samples of the max over "
          "the 30 trajectories (the cost of a vmapped batch); regulated: closed loop, per sample, "
          "steps >= 100 with |T - 360| < 5 K.")


if __name__ == "__main__":
    main()
