"""An imperfect actuator between a controller and the plant (the robustness suite's bias and lag).

The controller commands a; the plant receives

    a_b  = clip(a + bias, -1, 1)                                  bias in action units
    a_k  = a_b                                   at the first step (the lag starts at rest there)
    a_k  = alpha a_{k-1} + (1 - alpha) a_b,      alpha = exp(-dt / tau), afterwards

a first-order lag of time constant tau [min] sampled exactly under zero-order hold.  The coolant
map (equation 13) is affine, so the lag on a is the same lag on T_c.  The applied a_k is the
action of the task (reward's smoothness term, a_{t-1} in the observation, T_c in the metrics):
the actuator sits in front of the plant, as a wrapper of the environment would.  bias = 0 and
tau = 0 give a_k = clip(a) exactly, the protocol's unperturbed plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

Array = Any


@dataclass(frozen=True)
class Actuator:
    """Bias [action units, the range is 2] and lag time constant tau [min] of the actuator."""

    bias: float = 0.0
    tau: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.bias, (int, float)) and math.isfinite(self.bias) and abs(self.bias) <= 2.0):
            raise ValueError(f"Actuator.bias must be a number in [-2, 2] (action units), got {self.bias!r}")
        if not (isinstance(self.tau, (int, float)) and math.isfinite(self.tau) and self.tau >= 0):
            raise ValueError(f"Actuator.tau must be a finite number >= 0 [min], got {self.tau!r}")

    def alpha(self, dt: float) -> float:
        """The lag's weight on the previous applied action over a sample of dt [min] (0: no lag)."""
        return math.exp(-dt / self.tau) if self.tau > 0 else 0.0


def actuate(a: Array, prev: Array, first: Array, bias: Array, alpha: Array, xp: ModuleType = np) -> Array:
    """The applied action for the command ``a`` after ``prev`` (the previous applied action)."""
    a_b = xp.clip(a + bias, -1.0, 1.0)
    return xp.where(first, a_b, alpha * prev + (1.0 - alpha) * a_b)
