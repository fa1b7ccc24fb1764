"""Equations 11-13: the CSTR right-hand side, its Jacobian and the actuator map.

Every function is array-module generic: pass ``xp=numpy`` or ``xp=jax.numpy``.
Concentrations are in mol/L, temperatures in K, time in minutes.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from exotherm.model.params import CSTRParams

Array = Any


def rate_constant(T: Array, p: CSTRParams, xp: ModuleType = np) -> Array:
    """Arrhenius rate k(T) = k0 exp(-E/(R T)) [1/min] (equation 12)."""
    return p.k0 * xp.exp(-p.E_over_R / T)


def rhs(ca: Array, T: Array, Tc: Array, p: CSTRParams, xp: ModuleType = np) -> tuple[Array, Array]:
    """Time derivatives (dC_A/dt [mol/(L min)], dT/dt [K/min]) of equation 11."""
    r = rate_constant(T, p, xp) * ca
    flow = p.q / p.V
    dca = flow * (p.C_Af - ca) - r
    dT = (
        flow * (p.T_f - T)
        + (-p.delta_H / (p.rho * p.Cp)) * r
        + (p.UA / (p.V * p.rho * p.Cp)) * (Tc - T)
    )
    return dca, dT


def jacobian(ca: Array, T: Array, p: CSTRParams, xp: ModuleType = np) -> tuple[Array, Array, Array, Array]:
    """Analytic Jacobian entries (J11, J12, J21, J22) of :func:`rhs` w.r.t. (C_A, T)."""
    k = rate_constant(T, p, xp)
    dk_dT = k * p.E_over_R / (T * T)
    flow = p.q / p.V
    gain = -p.delta_H / (p.rho * p.Cp)
    cool = p.UA / (p.V * p.rho * p.Cp)
    j11 = -flow - k
    j12 = -dk_dT * ca
    j21 = gain * k
    j22 = -flow + gain * dk_dT * ca - cool
    return j11, j12, j21, j22


def coolant_temperature(action: Array, p: CSTRParams) -> Array:
    """Equation 13: normalised action a in [-1, 1] to coolant temperature T_c [K]."""
    return p.Tc_min + (action + 1.0) * 0.5 * (p.Tc_max - p.Tc_min)


def action_from_coolant(Tc: Array, p: CSTRParams) -> Array:
    """Inverse of :func:`coolant_temperature`."""
    return 2.0 * (Tc - p.Tc_min) / (p.Tc_max - p.Tc_min) - 1.0


def steady_coolant(ca: float, T: float, p: CSTRParams) -> float:
    """Coolant temperature [K] that holds (C_A, T) at rest in the T balance."""
    r = float(rate_constant(T, p)) * ca
    gain = -p.delta_H / (p.rho * p.Cp)
    cool = p.UA / (p.V * p.rho * p.Cp)
    return T - ((p.q / p.V) * (p.T_f - T) + gain * r) / cool


def steady_state(T: float, p: CSTRParams) -> tuple[float, float]:
    """Steady state with reactor temperature T [K]: returns (C_A [mol/L], T_c [K])."""
    k = float(rate_constant(T, p))
    flow = p.q / p.V
    ca = flow * p.C_Af / (flow + k)
    return ca, steady_coolant(ca, T, p)
