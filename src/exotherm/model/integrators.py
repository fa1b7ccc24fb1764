"""Integration of equation 11 over one sample, T_c held constant (zero-order hold).

``rk4_sample`` is the paper's fixed-step scheme (it may diverge once the reactor
ignites).  The accurate default is :func:`adaptive_sample`: the L-stable,
stiffly accurate Rosenbrock method RODAS4 (Hairer & Wanner) with its embedded
third-order error estimate and step-size control; see ``docs/model.md``
("Integration") for the method, the source of its coefficients and the measured
error and cost of each option.

The arithmetic is :mod:`exotherm.model.step_kernels`' (array-module generic: the
tableaux, ``rosenbrock_step``, ``control_step``, ``effective_tolerances``).  The loops that
drive the adaptive steps are written per backend because control flow differs, the
arithmetic does not: NumPy and scalar here, JAX (``lax.while_loop``) in
:mod:`exotherm.model.integrators_jax`; :func:`make` chooses one.
This module never imports JAX at module level (it must run on Python 3.10 with numpy 1.x).
"""

from __future__ import annotations

import math

import numpy as np

from exotherm.model import scalar_math
from exotherm.model.params import CSTRParams
from exotherm.model.step_kernels import (
    DEFAULT_TABLEAU,
    KINDS,  # noqa: F401  (the task's choices: TaskConfig.integrator)
    LAST_STRETCH,
    MAX_ATTEMPTS,
    Array,
    IntegratorSpec,
    RosenbrockTableau,
    SampleIntegrator,
    control_step,
    effective_tolerances,
    rk4_sample,
    rosenbrock_step,
)

#: "numpy": NumPy arrays (or scalars) of reactors; "scalar": one reactor on Python floats (the
#: Gymnasium env's hot path); "jax": JAX arrays (jit/vmap-able; :mod:`exotherm.model.integrators_jax`).
BACKENDS = ("numpy", "scalar", "jax")


def make(spec: IntegratorSpec, p: CSTRParams, dt: float, backend: str = "numpy") -> SampleIntegrator:
    """The one-sample integrator of ``spec`` over dt [min] for ``backend`` (see :data:`BACKENDS`).

    The one place where an integrator is chosen; every environment and the evaluator call it.
    """
    if backend == "jax":
        from exotherm.model import integrators_jax

        return integrators_jax.make(spec, p, dt)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if spec.kind == "paper":
        if backend == "scalar":
            def paper_scalar(ca, T, Tc):
                try:
                    return rk4_sample(ca, T, Tc, dt, p, spec.rk4_substeps, scalar_math)
                except ArithmeticError:  # overflow: a divergence, detected downstream
                    return math.nan, math.nan

            return paper_scalar

        def paper(ca, T, Tc):
            with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected downstream
                return rk4_sample(ca, T, Tc, dt, p, spec.rk4_substeps, np)

        return paper
    if backend == "scalar":
        return lambda ca, T, Tc: adaptive_sample_scalar(ca, T, Tc, dt, p, spec.rtol, spec.atol)[:2]
    return lambda ca, T, Tc: adaptive_sample(ca, T, Tc, dt, p, spec.rtol, spec.atol)[:2]


def adaptive_sample(
    ca: Array,
    T: Array,
    Tc: Array,
    dt: float,
    p: CSTRParams,
    rtol: float,
    atol: float,
    *,
    tableau: RosenbrockTableau = DEFAULT_TABLEAU,
    max_attempts: int = MAX_ATTEMPTS,
) -> tuple[Array, Array, Array]:
    """Integrate one sample of dt [min] with error-controlled RODAS4 steps (NumPy).

    Works on scalars and on arrays of many reactors (broadcast together); each
    reactor has its own step size, starting from h = dt, and finished reactors
    drop out of the loop.  Pure: no state is kept between calls.

    Returns (C_A, T, nfev): nfev is the number of right-hand-side evaluations
    per reactor (one Jacobian evaluation comes with every ``tableau.nfev`` of
    them).  A reactor that does not reach dt within ``max_attempts`` attempted
    steps comes back as NaN.
    """
    ca_a, T_a, Tc_a = np.broadcast_arrays(np.asarray(ca), np.asarray(T), np.asarray(Tc))
    dtype = np.result_type(ca_a, T_a, Tc_a)
    if not np.issubdtype(dtype, np.floating):
        dtype = np.dtype(np.float64)
    shape = ca_a.shape
    y_c = ca_a.astype(dtype).ravel()  # copies
    y_t = T_a.astype(dtype).ravel()
    tc = Tc_a.astype(dtype).ravel()
    n = y_c.size
    rtol_e, atol_e, h_min = effective_tolerances(rtol, atol, dt, p, dtype)
    rtol_e, atol_e = dtype.type(rtol_e), dtype.type(atol_e)
    t = np.zeros(n, dtype)
    h = np.full(n, dt, dtype)
    nfev = np.zeros(n, np.int64)
    idx = np.arange(n)
    for _ in range(max_attempts):
        if idx.size == 0:
            break
        t_i = t[idx]
        rem = dtype.type(dt) - t_i
        last = LAST_STRETCH * h[idx] >= rem
        hs = np.where(last, rem, h[idx])
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # bad trials are rejected
            c1, T1, err = rosenbrock_step(y_c[idx], y_t[idx], tc[idx], hs, p, rtol_e, atol_e, np, tableau)
        nfev[idx] += tableau.nfev
        acc, t_new, h_new = control_step(err, hs, t_i, last, dt, h_min, np, tableau)
        y_c[idx] = np.where(acc, c1, y_c[idx])
        y_t[idx] = np.where(acc, T1, y_t[idx])
        t[idx] = t_new
        h[idx] = h_new
        idx = idx[~(acc & last)]
    if idx.size:
        y_c[idx] = np.nan
        y_t[idx] = np.nan
    out_c, out_t, out_n = y_c.reshape(shape), y_t.reshape(shape), nfev.reshape(shape)
    if not shape:
        return out_c[()], out_t[()], int(out_n)
    return out_c, out_t, out_n


def adaptive_sample_scalar(
    ca: float,
    T: float,
    Tc: float,
    dt: float,
    p: CSTRParams,
    rtol: float,
    atol: float,
    *,
    tableau: RosenbrockTableau = DEFAULT_TABLEAU,
    max_attempts: int = MAX_ATTEMPTS,
) -> tuple[float, float, int]:
    """:func:`adaptive_sample` for one reactor on Python floats (same kernel, same control).

    The Gymnasium env's hot path: the kernel runs on :mod:`exotherm.model.scalar_math`
    instead of NumPy 0-d arrays, about ten times faster.  Results equal the NumPy
    driver's to rounding.  A trial step whose arithmetic fails (overflow, division
    by zero) is rejected like a non-finite one in NumPy.
    """
    rtol_e, atol_e, h_min = effective_tolerances(rtol, atol, dt, p, np.float64)
    t, h, nfev = 0.0, float(dt), 0
    ca, T, Tc = float(ca), float(T), float(Tc)
    for _ in range(max_attempts):
        rem = dt - t
        last = LAST_STRETCH * h >= rem
        hs = rem if last else h
        try:
            c1, T1, err = rosenbrock_step(ca, T, Tc, hs, p, rtol_e, atol_e, scalar_math, tableau)
        except ArithmeticError:
            c1, T1, err = ca, T, math.inf
        nfev += tableau.nfev
        accepted, t, h = control_step(err, hs, t, last, dt, h_min, scalar_math, tableau)
        if accepted:
            ca, T = c1, T1
            if last:
                return ca, T, nfev
    return math.nan, math.nan, nfev
