"""Integration of equation 11 over one sample, T_c held constant (zero-order hold).

``rk4_sample`` is the paper's fixed-step scheme (it may diverge once the reactor
ignites).  The accurate default lives beside it; see ``docs/model.md`` for the
measured error and cost of each.  Kernels are array-module generic (``xp``);
the loops that drive adaptive steps are written per backend (NumPy here, JAX in
``integrators_jax``) because control flow differs, the arithmetic does not.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from exotherm.model.dynamics import rhs
from exotherm.model.params import CSTRParams

Array = Any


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
