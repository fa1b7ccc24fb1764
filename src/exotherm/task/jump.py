"""The jump detector on the noisy measurement: the flag a deployed controller can compute.

The +20 K disturbance is applied at the start of step k (``core.transition``); a controller
that sees only the measurement learns of it from the next measured T.  The detector (the
one the DP-reward-obs controller and the JAX shield use, ``exotherm.safety.shield``):

* after acting a_t on the measurement (C_A, T)_t it predicts the next T with the task's own
  integrator and no jump (:func:`advance`): T_pred = f_T(C_A_t, T_t, a_t);
* at the next measurement T_{t+1} the innovation is T_{t+1} - T_pred; the flag is raised when
  it exceeds :data:`JUMP_DETECT_K` (10 K: half the jump; the innovation without a jump is the
  measurement noise propagated through one step, well below 1 K), or when the step count is
  past the task's disturbance window (the jump comes once, in that window), and it stays
  raised for the rest of the episode (:func:`flag`).

Every function is array-module generic (``xp``: NumPy or ``jax.numpy``), as
:mod:`exotherm.task.core`; the two backends share these lines.  Measured false-alarm and
detection-delay rates on the protocol's scenarios: ``docs/model.md`` ("The jump flag").
"""

from __future__ import annotations

from types import ModuleType
from typing import Any, NamedTuple

import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.task import core
from exotherm.task.config import TaskConfig

Array = Any

#: A measured T this much above the one-step prediction marks the disturbance [K].
JUMP_DETECT_K = 10.0


class DetectorState(NamedTuple):
    """The detector's memory (a JAX pytree too): steps taken, flag, predicted next T [K]."""

    t: Array  # decisions taken in this episode (int)
    jumped: Array  # the flag, latched (bool)
    T_pred: Array  # predicted T at the next measurement [K]; +inf before the first decision


def init(xp: ModuleType = np) -> DetectorState:
    """The state at reset: no decision taken, no jump seen, nothing predicted."""
    return DetectorState(t=xp.zeros((), xp.int32), jumped=xp.zeros((), bool), T_pred=xp.full((), xp.inf))


def flag(det: DetectorState, T_meas: Array, task: TaskConfig, xp: ModuleType = np) -> Array:
    """The jump flag at the measurement ``T_meas`` [K]: latched, innovation above the threshold,
    or past the disturbance window of ``task``'s mode (the jump of step k is applied at the start of step k)."""
    return det.jumped | (T_meas - det.T_pred > JUMP_DETECT_K) | (det.t > task.disturbance_steps[1])


def predict_T(ca_meas: Array, T_meas: Array, a: Array, integrate: core.Integrator, model: CSTRParams,
              task: TaskConfig, xp: ModuleType = np) -> Array:
    """The next T [K] from the measured (C_A, T) under action ``a``, without a jump (the task's integrator)."""
    zero = xp.zeros(xp.shape(ca_meas), xp.int32)
    state = core.CSTRState(ca=ca_meas, T=T_meas, prev_action=a, t=zero, disturbance_step=zero - 1)
    nxt = core.transition(state, a, integrate, model, task, xp)[0]  # its cost is not read
    return nxt.T


def advance(det: DetectorState, jumped: Array, ca_meas: Array, T_meas: Array, a: Array, integrate: core.Integrator,
            model: CSTRParams, task: TaskConfig, xp: ModuleType = np) -> DetectorState:
    """The state after acting ``a`` at the measurement (C_A, T) whose flag was ``jumped``."""
    return DetectorState(t=det.t + 1, jumped=jumped, T_pred=predict_T(ca_meas, T_meas, a, integrate, model, task, xp))
