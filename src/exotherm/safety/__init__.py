"""Safety behind any policy, on the DP's safe sets: the one owner of the sets, the filter and the shield.

* :mod:`~exotherm.safety.sets` -- the safe sets: the DP's window-aware S_t and time-blind robust set
  (from the oracle's tables and viability margins) and the simulated jump-then-full-cooling set.
* :mod:`~exotherm.safety.filter` -- the **filter**: the predictive safety filter (CasADi + IPOPT),
  the action closest to a proposal for which a safe backup plan exists; at deployment.
* :mod:`~exotherm.safety.shield` -- the **shield**: the DP-table action bound a = min(a_RL, a_max)
  (JAX), in the training loop and at deployment.
* :mod:`~exotherm.safety.gym` -- the filter as a Gymnasium wrapper.

Here: the names of the DP's sets a filter or shield guards (light, for the run config's schema).
See docs/control.md.
"""

from __future__ import annotations

from typing import Any

#: Which of the DP's sets a filter or shield guards: ``windowed`` (S_t of the task's disturbance window;
#: the step is counted) or ``robust`` (time-blind: the jump at any step).
SAFE_SETS = ("windowed", "robust")
DEFAULT_SAFE_SET = "windowed"


def check_safe_set(safe_set: Any) -> str:
    """``safe_set`` if it is one of :data:`SAFE_SETS` (a one-line ValueError otherwise)."""
    if safe_set not in SAFE_SETS:
        raise ValueError(f"safe set must be one of {SAFE_SETS}, got {safe_set!r}")
    return str(safe_set)


__all__ = ["DEFAULT_SAFE_SET", "SAFE_SETS", "check_safe_set"]
