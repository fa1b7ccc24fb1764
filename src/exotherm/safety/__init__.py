"""Safety behind any policy, on the DP's safe sets: the one owner of the sets, the filter and the shield.

* :mod:`~exotherm.safety.sets` -- the safe sets: the DP's window-aware S_t and time-blind robust set
  (from the oracle's tables and viability margins) and the simulated jump-then-full-cooling set.
* :mod:`~exotherm.safety.filter` -- the **filter**: the predictive safety filter (CasADi + IPOPT),
  the action closest to a proposal for which a safe backup plan exists; at deployment.
* :mod:`~exotherm.safety.shield` -- the **shield**: the DP-table action bound a = min(a_RL, a_max)
  (JAX), in the training loop and at deployment.
* :mod:`~exotherm.safety.gym` -- the filter as a Gymnasium wrapper.

Here: the names of the DP's sets a filter or shield guards and the filter's default horizon (light, for the run
config's schema and the controller catalogue).
See docs/control.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from exotherm.task.config import TaskConfig

#: Which of the DP's sets a filter or shield guards: ``windowed`` (S_t of the task's disturbance window;
#: the step is counted) or ``robust`` (time-blind: the jump at any step).
SAFE_SETS = ("windowed", "robust")
DEFAULT_SAFE_SET = "windowed"
#: The filter's horizon N [steps] by default: every filter row in docs/results was computed with it.  N = 10 meets
#: the speed target of docs/control.md ("Filter speed") at the same steps above T_hard on the scenarios measured.
FILTER_HORIZON = 20


def check_safe_set(safe_set: Any) -> str:
    """``safe_set`` if it is one of :data:`SAFE_SETS` (a one-line ValueError otherwise)."""
    if safe_set not in SAFE_SETS:
        raise ValueError(f"safe set must be one of {SAFE_SETS}, got {safe_set!r}")
    return str(safe_set)


def check_filter_horizon(horizon: Any) -> int:
    """``horizon`` if it is an integer >= 1 (the filter's N, steps; a one-line ValueError otherwise)."""
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"filter_horizon must be an integer >= 1 (steps), got {horizon!r}")
    return horizon


def check_window_margin(margin: Any, safe_set: str | None = DEFAULT_SAFE_SET) -> int:
    """``margin`` if it is an integer >= 0 (steps the guarded disturbance window is widened by on each side),
    and 0 unless ``safe_set`` is the window-aware one (the time-blind set has no window to widen)."""
    if isinstance(margin, bool) or not isinstance(margin, int) or margin < 0:
        raise ValueError(f"window_margin must be an integer >= 0 (steps), got {margin!r}")
    if margin and safe_set != "windowed":
        raise ValueError(f"window_margin needs the window-aware set (safe set 'windowed'), got {safe_set!r}")
    return margin


def widen_window(task: TaskConfig, margin: int) -> TaskConfig:
    """``task`` with its own mode's disturbance window widened by ``margin`` steps on each side (clipped to
    step 0 and the last step): the task a filter or shield guards when the plant's window is uncertain."""
    check_window_margin(margin)
    if margin == 0:
        return task
    lo, hi = task.disturbance_steps
    window = (max(0, lo - margin), min(task.horizon - 1, hi + margin))
    field = "train_disturbance_steps" if task.mode == "train" else "eval_disturbance_steps"
    return task.replace(**{field: window})


__all__ = ["DEFAULT_SAFE_SET", "FILTER_HORIZON", "SAFE_SETS", "check_filter_horizon", "check_safe_set",
           "check_window_margin", "widen_window"]
