"""A proportional-integral temperature controller acting through the coolant.

The controller is array-module generic (``xp``): it drives one Gymnasium env,
a NumPy vector env or a vmapped JAX env with the same arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from exotherm.model.dynamics import action_from_coolant, steady_state
from exotherm.model.params import CSTRParams

Array = Any


@dataclass(frozen=True)
class PIController:
    """a = bias - kp (T - T_sp) - ki * integral(T - T_sp) dt, clipped to [-1, 1].

    kp in normalised action per K, ki in normalised action per (K min), dt in min.
    ``bias`` is the action that holds the steady state at T_sp.  The integral is
    frozen while the action saturates (conditional-integration anti-windup).
    """

    kp: float
    ki: float
    setpoint_T: float
    bias: float
    dt: float

    @classmethod
    def tuned(cls, params: CSTRParams, setpoint_T: float = 360.0, dt: float = 0.05,
              coolant_gain: float = 5.0, integral_time: float = 2.0) -> PIController:
        """A stabilising default: ``coolant_gain`` K of coolant per K of error, integral time [min].

        Open loop the steady state at 360 K has an eigenvalue of about +3.4 1/min; the
        coolant acts with UA/(V rho Cp) ~ 2.1 1/min, so gains above ~2 K/K stabilise it.
        """
        _, Tc_ss = steady_state(setpoint_T, params)
        per_kelvin = 2.0 / (params.Tc_max - params.Tc_min)  # normalised action per K of coolant
        kp = coolant_gain * per_kelvin
        ki = 0.0 if integral_time <= 0 else kp / integral_time
        return cls(kp=kp, ki=ki, setpoint_T=setpoint_T, bias=float(action_from_coolant(Tc_ss, params)), dt=dt)

    def initial_integral(self, shape: tuple[int, ...] = (), xp: ModuleType = np) -> Array:
        return xp.zeros(shape)

    def act(self, T_measured: Array, integral: Array, xp: ModuleType = np) -> tuple[Array, Array]:
        """(action in [-1, 1], updated integral [K min]) from a measured temperature [K]."""
        error = T_measured - self.setpoint_T
        raw = self.bias - self.kp * error - self.ki * integral
        saturated = (raw > 1.0) | (raw < -1.0)
        integral = xp.where(saturated, integral, integral + error * self.dt)
        return xp.clip(raw, -1.0, 1.0), integral
