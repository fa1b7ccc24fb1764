"""JAX drivers of the CSTR integrators (jit- and vmap-able, float32 or float64).

The arithmetic is that of :mod:`exotherm.model.step_kernels` called with
``xp=jax.numpy``: the Rosenbrock kernel :func:`~exotherm.model.step_kernels.rosenbrock_step`,
the step-size controller :func:`~exotherm.model.step_kernels.control_step` and
:func:`~exotherm.model.step_kernels.effective_tolerances`.  Only the loop is
written here, as a ``lax.while_loop`` over attempted steps, with finished
reactors masked.  Under ``vmap`` (or on arrays of reactors) the loop runs until
the slowest reactor is done, so the cost of a batch is that of its most
expensive member; the masked ones keep their result.

Precision: the working dtype is that of the state (float32 unless x64 is
enabled).  rtol/atol are raised to ``EPS_FACTOR * eps(dtype)`` (float32:
1.9e-6, i.e. about 7e-4 K at 360 K) so that the controller never chases an
error below rounding noise; a step of ``h_min`` is accepted regardless, and a
reactor not done after ``MAX_ATTEMPTS`` attempts returns NaN (never a silently
wrong state).  See ``docs/model.md`` ("Integration") for the measured
float32-versus-float64 differences.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import lax

from exotherm.model.params import CSTRParams
from exotherm.model.step_kernels import (
    DEFAULT_TABLEAU,
    LAST_STRETCH,
    MAX_ATTEMPTS,
    IntegratorSpec,
    RosenbrockTableau,
    SampleIntegrator,
    control_step,
    effective_tolerances,
    rk4_sample,
    rosenbrock_step,
)

Array = Any


class _Carry(NamedTuple):
    ca: Array
    T: Array
    t: Array  # time reached within the sample [min]
    h: Array  # next step size to try [min]
    active: Array  # not yet at dt
    nfev: Array
    it: Array  # attempts made (scalar)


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
    """JAX twin of :func:`exotherm.model.integrators.adaptive_sample`.

    ``ca``, ``T``, ``Tc`` broadcast together (scalars or arrays of reactors);
    dt, rtol and atol are static Python floats; ``p``'s fields may be traced.  Returns (C_A, T, nfev) with
    nfev (int32) the right-hand-side evaluations of each reactor.
    """
    dtype = jnp.result_type(ca, T, Tc)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    ca, T, Tc = (jnp.asarray(x, dtype) for x in (ca, T, Tc))
    ca, T, Tc = jnp.broadcast_arrays(ca, T, Tc)
    rtol_e, atol_e, h_min = effective_tolerances(rtol, atol, dt, p, dtype, jnp)
    dt_a = jnp.asarray(dt, dtype)

    def cond(c: _Carry) -> Array:
        return jnp.any(c.active) & (c.it < max_attempts)

    def body(c: _Carry) -> _Carry:
        rem = dt_a - c.t
        last = LAST_STRETCH * c.h >= rem
        hs = jnp.where(last, rem, c.h)
        # Finished reactors take a harmless dummy step (h = dt) whose result is discarded.
        hs = jnp.where(c.active, hs, dt_a)
        ca1, T1, err = rosenbrock_step(c.ca, c.T, Tc, hs, p, rtol_e, atol_e, jnp, tableau)
        acc, t_new, h_new = control_step(err, hs, c.t, last, dt_a, h_min, jnp, tableau)
        take = c.active & acc
        return _Carry(
            ca=jnp.where(take, ca1, c.ca),
            T=jnp.where(take, T1, c.T),
            t=jnp.where(c.active, t_new, c.t),
            h=jnp.where(c.active, h_new, c.h),
            active=c.active & ~(acc & last),
            nfev=c.nfev + jnp.where(c.active, tableau.nfev, 0).astype(jnp.int32),
            it=c.it + 1,
        )

    init = _Carry(
        ca=ca,
        T=T,
        t=jnp.zeros_like(ca),
        h=jnp.full_like(ca, dt),
        active=jnp.ones(ca.shape, bool),
        nfev=jnp.zeros(ca.shape, jnp.int32),
        it=jnp.asarray(0, jnp.int32),
    )
    out = lax.while_loop(cond, body, init)
    nan = jnp.asarray(jnp.nan, dtype)
    return jnp.where(out.active, nan, out.ca), jnp.where(out.active, nan, out.T), out.nfev


def make(spec: IntegratorSpec, p: CSTRParams, dt: float) -> SampleIntegrator:
    """JAX twin of :func:`exotherm.model.integrators.make` (``spec`` is static)."""
    if spec.kind == "adaptive":
        return lambda ca, T, Tc: adaptive_sample(ca, T, Tc, dt, p, spec.rtol, spec.atol)[:2]
    return lambda ca, T, Tc: rk4_sample(ca, T, Tc, dt, p, spec.rk4_substeps, jnp)


__all__ = ["adaptive_sample", "make"]
