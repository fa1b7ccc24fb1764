"""Proposals that try to break a safety layer: always heat, random actions, heat up to the set's edge.

    exotherm evaluate --controller exotherm.safety.adversaries:always_heat --filter --out DIR
    exotherm evaluate --controller exotherm.safety.adversaries:random_actions --shield --out DIR
    exotherm evaluate --controller exotherm.safety.adversaries:boundary_heater --filter --out DIR

No one would deploy them: they try the guarantee of the filter and the shield (no avoidable step
above T_hard: none in a scenario the DP can save) with proposals the safety layer was never tuned
on.  :class:`AlwaysHeat` proposes a = +1 at every step; :class:`RandomActions` draws a ~ U[-1, 1]
(seeded by the episode, so every evaluation proposes the same); :class:`BoundaryHeater` heats while
the measured T is more than ``gap`` K below the window-aware set's boundary T_max_t(C_A) at its step
and cools above it, the proposal that presses hardest on the set's edge.  Each is a user's
controller of :mod:`exotherm.evaluation.user` (``act(obs)``, ``reset``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.safety.sets import WindowedSafeSet, dp_windowed_set
from exotherm.task.config import TaskConfig

RANDOM_SEED = 20261221  # RandomActions' stream: (this seed, episode)


class AlwaysHeat:
    """a = +1 at every step."""

    def act(self, obs: np.ndarray) -> float:
        return 1.0


class RandomActions:
    """a ~ U[-1, 1], the stream seeded by (``seed``, episode): the same proposals in every evaluation."""

    def __init__(self, seed: int = RANDOM_SEED) -> None:
        self.seed = int(seed)
        self.reset(0, None)

    def reset(self, episode: int, scenarios: Any) -> None:
        self._rng = np.random.default_rng([self.seed, int(episode)])

    def act(self, obs: np.ndarray) -> float:
        return float(self._rng.uniform(-1.0, 1.0))


class BoundaryHeater:
    """Heat (a = +1) while the measured T < T_max_t(C_A) - ``gap`` [K], else cool (a = -1).

    T_max_t is the window-aware set's boundary at the heater's own step t (it counts its steps; from
    the window's end on, the last row), interpolated linearly in C_A [mol/L]."""

    def __init__(self, safe_set: WindowedSafeSet, gap: float = 1.0) -> None:
        if not isinstance(safe_set, WindowedSafeSet):
            raise ValueError(f"safe_set must be a WindowedSafeSet, got {type(safe_set).__name__}")
        if not (isinstance(gap, (int, float)) and np.isfinite(gap) and gap >= 0):
            raise ValueError(f"gap must be a number >= 0 [K], got {gap!r}")
        self.safe_set, self.gap = safe_set, float(gap)
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def boundary(self, ca: float) -> float:
        """T_max [K] of the set at C_A ``ca`` and the heater's current step."""
        s = self.safe_set
        row = s.T_max[min(self._t, s.T_max.shape[0] - 1)]
        return float(np.interp(ca, s.ca, row))

    def act(self, obs: np.ndarray) -> float:
        ca, T = float(obs[0]), float(obs[1])
        a = 1.0 if T < self.boundary(ca) - self.gap else -1.0
        self._t += 1
        return a


def always_heat() -> AlwaysHeat:
    """``--controller exotherm.safety.adversaries:always_heat``."""
    return AlwaysHeat()


def random_actions() -> RandomActions:
    """``--controller exotherm.safety.adversaries:random_actions``."""
    return RandomActions()


def boundary_heater(model: CSTRParams, task: TaskConfig) -> BoundaryHeater:
    """``--controller exotherm.safety.adversaries:boundary_heater``: on the DP's window-aware set of (model, task)."""
    return BoundaryHeater(dp_windowed_set(model, task))
