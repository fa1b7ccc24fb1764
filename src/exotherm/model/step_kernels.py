"""The arithmetic of one integration step of equation 11, array-module generic (``xp``).

:func:`rk4_step` / :func:`rk4_sample` (the paper's fixed-step scheme), the Rosenbrock tableaux
(:data:`RODAS4`, the default, and :data:`RODAS3`), :func:`rosenbrock_step` (one attempted step),
:func:`effective_tolerances` and :func:`control_step` (accept/reject and the next step size), and
the integrator settings :class:`IntegratorSpec`.  The loops that drive them are
:mod:`exotherm.model.integrators` (NumPy, scalar) and :mod:`exotherm.model.integrators_jax` (JAX);
``docs/model.md`` ("Integration") has the method and its measured error and cost.
This module never imports JAX.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from exotherm.model.dynamics import jacobian, rhs
from exotherm.model.params import CSTRParams

Array = Any
#: ``integrate(ca, T, Tc) -> (ca, T)`` over one sample (T_c held).
SampleIntegrator = Callable[[Array, Array, Array], tuple[Array, Array]]

#: "adaptive": RODAS4 with error control (the accurate default); "paper": plain RK4 (may diverge).
KINDS = ("adaptive", "paper")


@dataclass(frozen=True)
class IntegratorSpec:
    """The integrator settings of a simulation; the task holds them (``TaskConfig.integrator_spec``)."""

    kind: str = "adaptive"
    rtol: float = 1e-7  # relative tolerance of the adaptive integrator
    atol: float = 1e-7  # absolute tolerance of the adaptive integrator (state units)
    rk4_substeps: int = 1  # RK4 steps per sample for kind="paper"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"integrator must be one of {KINDS}, got {self.kind!r}")


def rk4_step(ca: Array, T: Array, Tc: Array, h: float, p: CSTRParams, xp: ModuleType = np) -> tuple[Array, Array]:
    """One classical fourth-order Runge-Kutta step of length h [min]."""
    k1c, k1t = rhs(ca, T, Tc, p, xp)
    k2c, k2t = rhs(ca + 0.5 * h * k1c, T + 0.5 * h * k1t, Tc, p, xp)
    k3c, k3t = rhs(ca + 0.5 * h * k2c, T + 0.5 * h * k2t, Tc, p, xp)
    k4c, k4t = rhs(ca + h * k3c, T + h * k3t, Tc, p, xp)
    ca_new = ca + (h / 6.0) * (k1c + 2.0 * k2c + 2.0 * k3c + k4c)
    T_new = T + (h / 6.0) * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
    return ca_new, T_new


def rk4_sample(
    ca: Array, T: Array, Tc: Array, dt: float, p: CSTRParams, substeps: int = 1, xp: ModuleType = np
) -> tuple[Array, Array]:
    """The paper's integrator: ``substeps`` RK4 steps over one sample of dt [min]."""
    h = dt / substeps
    for _ in range(substeps):
        ca, T = rk4_step(ca, T, Tc, h, p, xp)
    return ca, T


# ---------------------------------------------------------------------------
# Rosenbrock methods
# ---------------------------------------------------------------------------


class RosenbrockTableau(NamedTuple):
    """A Rosenbrock method for an autonomous system in the increment form

        (I / (h gamma) - J) K_i = f(y0 + sum_j a_ij K_j) + sum_j (c_ij / h) K_j
        y1 = y0 + sum_i m_i K_i,      error estimate  sum_i e_i K_i

    (J = df/dy at y0; the K_i are increments in state units).  ``a`` and ``c``
    hold the strictly lower-triangular rows; ``new_f[i]`` is False where stage
    i reuses the function value of stage i-1 (its a-row equals the previous one).
    """

    name: str
    gamma: float
    a: tuple[tuple[float, ...], ...]
    c: tuple[tuple[float, ...], ...]
    m: tuple[float, ...]
    e: tuple[float, ...]
    new_f: tuple[bool, ...]
    order: int  # order of the propagated solution
    err_order: int  # the error estimate is O(h^err_order): controller exponent 1/err_order

    @property
    def nfev(self) -> int:
        """Right-hand-side evaluations per attempted step (plus one Jacobian)."""
        return sum(self.new_f)


# RODAS4: Hairer & Wanner, "Solving Ordinary Differential Equations II", 2nd ed.
# (Springer 1996), Section VI.4 / the code RODAS (method 1), here in the
# increment form with the transformed coefficients as published there and in
# Sandu et al. (1997), "Benchmarking stiff ODE solvers for atmospheric
# chemistry problems II: Rosenbrock solvers", Atmos. Environ. 31(20).
# Order 4, embedded order 3, L-stable and stiffly accurate (y1 = Y_6 + K_6, so
# the error estimate is K_6).  Verified by tests/test_integrators.py
# (convergence order 4 of y1, 3 of the embedded solution).
RODAS4 = RosenbrockTableau(
    name="RODAS4",
    gamma=0.25,
    a=(
        (),
        (1.544,),
        (0.9466785280815826, 0.2557011698983284),
        (3.314825187068521, 2.896124015972201, 0.9986419139977817),
        (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895),
        (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 1.0),
    ),
    c=(
        (),
        (-5.6688,),
        (-2.430093356833875, -0.2063599157091915),
        (-0.1073529058151375, -9.594562251023355, -20.47028614809616),
        (7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160),
        (8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054),
    ),
    m=(1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 1.0, 1.0),
    e=(0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
    new_f=(True, True, True, True, True, True),
    order=4,
    err_order=4,
)

# RODAS3: Sandu et al. (1997), same paper; order 3, embedded order 2, L-stable,
# stiffly accurate; three function evaluations per step (stage 2 reuses f(y0)).
# Kept as a cheaper alternative for comparison (see benchmarks/integrator_accuracy.py).
RODAS3 = RosenbrockTableau(
    name="RODAS3",
    gamma=0.5,
    a=((), (0.0,), (2.0, 0.0), (2.0, 0.0, 1.0)),
    c=((), (4.0,), (1.0, -1.0), (1.0, -1.0, -8.0 / 3.0)),
    m=(2.0, 0.0, 1.0, 1.0),
    e=(0.0, 0.0, 0.0, 1.0),
    new_f=(True, False, True, True),
    order=3,
    err_order=3,
)

DEFAULT_TABLEAU = RODAS4

# Step-size controller (Hairer & Wanner's standard choices).
SAFETY = 0.9  # safety factor on the optimal step
FAC_MIN = 0.2  # most the step may shrink after one attempt
FAC_MAX = 6.0  # most the step may grow after an accepted step
# The stage matrix I/(h gamma) - J must stay safely non-singular: a step with
# h*gamma*lambda_max(J) >= STIFF_GROWTH_LIMIT (an exploding mode, lambda > 0) is
# rejected outright; error control would reject it anyway, this keeps a
# near-singular solve from ever being accepted by chance.
STIFF_GROWTH_LIMIT = 0.5
# Tolerances below the resolution of the working precision cannot be met: the
# effective rtol is at least EPS_FACTOR * eps(dtype), atol at least
# EPS_FACTOR * eps * C_Af (float64: 3.6e-15, no effect at the defaults;
# float32: 1.9e-6, i.e. 7e-4 K at 360 K; measured per-sample float32 error
# 4e-4 K below 400 K, and 20% fewer RHS evaluations than with 4 eps).
EPS_FACTOR = 16.0
# Smallest step, as a fraction of dt (or of the dtype's resolution of dt, if
# larger).  A step this small is accepted whatever its error estimate, so that
# every sample terminates; the result is then still finite-checked by the caller.
H_MIN_FRACTION = 1e-5
# Attempted steps per sample before a reactor is declared failed: its state is
# returned as NaN (never a silently wrong number), which the environment reports
# as a divergence.  The measured trajectory set needs at most 137 attempts at
# rtol = atol = 1e-7 and 234 at 1e-8 (a passing ignition front); tolerances
# much below 1e-10 can exhaust the limit there, and then return NaN.
MAX_ATTEMPTS = 2000
# A step that would leave less than 1% of itself to the end of the sample is
# stretched to reach dt (no sliver steps).
LAST_STRETCH = 1.01


def rosenbrock_step(
    ca: Array,
    T: Array,
    Tc: Array,
    h: Array,
    p: CSTRParams,
    rtol: Array,
    atol: Array,
    xp: ModuleType = np,
    tableau: RosenbrockTableau = DEFAULT_TABLEAU,
) -> tuple[Array, Array, Array]:
    """One attempted Rosenbrock step of length h [min] from (C_A, T), T_c held.

    Returns the proposed (C_A, T) and the scaled RMS error norm of the embedded
    estimate, ``sqrt(mean((e_i / (atol + rtol * max(|y0_i|, |y1_i|)))^2))``
    (accept if <= 1).  The norm is +inf where the step is unusable (a non-finite
    proposal, or a stage matrix near singularity).  The 2x2 stage systems are
    solved in closed form (Cramer's rule) with the analytic Jacobian.
    Cost: ``tableau.nfev`` right-hand sides and one Jacobian.
    """
    j11, j12, j21, j22 = jacobian(ca, T, p, xp)
    g = 1.0 / (h * tableau.gamma)
    m11 = g - j11
    m22 = g - j22
    inv_det = 1.0 / (m11 * m22 - j12 * j21)
    inv_h = 1.0 / h
    kc: list[Array] = []
    kt: list[Array] = []
    fc = ft = None
    for i in range(len(tableau.m)):
        if tableau.new_f[i]:
            yc, yt = ca, T
            for j, aij in enumerate(tableau.a[i]):
                if aij != 0.0:
                    yc = yc + aij * kc[j]
                    yt = yt + aij * kt[j]
            fc, ft = rhs(yc, yt, Tc, p, xp)
        rc, rt = fc, ft
        for j, cij in enumerate(tableau.c[i]):
            if cij != 0.0:
                rc = rc + (cij * inv_h) * kc[j]
                rt = rt + (cij * inv_h) * kt[j]
        kc.append((m22 * rc + j12 * rt) * inv_det)
        kt.append((j21 * rc + m11 * rt) * inv_det)
    ca1, T1 = ca, T
    ec = et = 0.0
    for i in range(len(tableau.m)):
        if tableau.m[i] != 0.0:
            ca1 = ca1 + tableau.m[i] * kc[i]
            T1 = T1 + tableau.m[i] * kt[i]
        if tableau.e[i] != 0.0:
            ec = ec + tableau.e[i] * kc[i]
            et = et + tableau.e[i] * kt[i]
    sc = atol + rtol * xp.maximum(xp.abs(ca), xp.abs(ca1))
    st = atol + rtol * xp.maximum(xp.abs(T), xp.abs(T1))
    err = xp.sqrt(0.5 * ((ec / sc) ** 2 + (et / st) ** 2))
    # Largest real part of the eigenvalues of J (2x2, closed form).
    half_tr = 0.5 * (j11 + j22)
    disc = half_tr * half_tr - (j11 * j22 - j12 * j21)
    lam_max = half_tr + xp.sqrt(xp.maximum(disc, 0.0))
    usable = (h * tableau.gamma * lam_max < STIFF_GROWTH_LIMIT) & xp.isfinite(err)
    err = xp.where(usable, err, xp.inf)
    return ca1, T1, err


def effective_tolerances(rtol: float, atol: float, dt: float, p: CSTRParams, dtype: Any,
                         xp: ModuleType = np) -> tuple[float, float, float]:
    """(rtol, atol, h_min) actually used in the working precision ``dtype``.

    rtol and atol are raised to EPS_FACTOR times the dtype's resolution (so that
    float32 never chases an error below its rounding noise), and h_min is
    H_MIN_FRACTION * dt but at least 64 eps * dt (so that t + h != t).  ``atol``
    is an array (``xp.maximum``) only where C_Af is one (a traced JAX parameter).
    """
    eps = float(np.finfo(dtype).eps)
    rtol_e = max(float(rtol), EPS_FACTOR * eps)
    atol_floor = EPS_FACTOR * eps * p.C_Af
    atol_e = max(float(atol), atol_floor) if isinstance(atol_floor, (int, float)) else xp.maximum(atol, atol_floor)
    h_min = max(H_MIN_FRACTION, 64.0 * eps) * dt
    return rtol_e, atol_e, h_min


def control_step(
    err: Array,
    hs: Array,
    t: Array,
    last: Array,
    dt: float,
    h_min: float,
    xp: ModuleType = np,
    tableau: RosenbrockTableau = DEFAULT_TABLEAU,
) -> tuple[Array, Array, Array]:
    """Accept/reject an attempted step of length ``hs`` and propose the next one.

    ``last`` marks attempts that end exactly at dt.  Returns (accepted, t_new,
    h_new).  The new step is hs * clip(SAFETY * err^(-1/err_order), FAC_MIN,
    FAC_MAX), never growing after a rejection; a step of h_min or less is
    accepted whatever its error (termination guarantee).
    """
    accepted = (err <= 1.0) | (hs <= h_min)
    safe_err = xp.maximum(err, 1e-10)  # err = 0 -> maximal growth; err = inf -> FAC_MIN
    fac = xp.clip(SAFETY * safe_err ** (-1.0 / tableau.err_order), FAC_MIN, FAC_MAX)
    fac = xp.where(accepted, fac, xp.minimum(fac, 1.0))
    h_new = xp.maximum(hs * fac, h_min)
    t_new = xp.where(accepted, xp.where(last, dt, t + hs), t)
    return accepted, t_new, h_new
