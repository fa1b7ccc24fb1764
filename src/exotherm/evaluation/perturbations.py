"""Perturbations of the evaluated plant (the robustness suite, ``exotherm robustness``).

A perturbation changes the PLANT at evaluation only -- the reactor, the task's disturbance,
noise and initial states, or the actuator in front of it -- never a controller: policies,
the PI tuning, the NMPC and the safety filter keep the nominal model they were built with,
so a model mismatch hurts the model-based controllers too.  Each kind (:data:`KINDS`) maps
one number (a pair for ``disturbance_window``) to a change of (model, task, actuator):

=======================  ============  ==================================================
kind                     value         plant
=======================  ============  ==================================================
UA k0 delta_H E_over_R   % (> -100)    CSTRParams.<field> x (1 + value/100)
C_Af T_f
disturbance_magnitude    K (>= 0)      the jump of T (nominal 20 K)
disturbance_window       [lo, hi]      the eval disturbance step ~ U{lo..hi} (nominal 60-80)
noise_scale              x (>= 0)      measurement noise sigma x value (C_A and T)
init_T_widen             K (>= 0)      T(0) ~ U[345 - v, 365 + v]
init_CA_widen            mol/L (>= 0)  C_A(0) ~ U[max(0, 0.6 - v), 1.0 + v]
actuator_bias            a (|v| <= 1)  a + v, clipped (:mod:`~exotherm.evaluation.actuator`)
actuator_lag             min (>= 0)    first-order lag of time constant v on T_c
=======================  ============  ==================================================

A point is a tuple of (kind, value) pairs (one for a line of a one-at-a-time sweep, two for a
cell of a two-axis grid); :func:`plant` applies it.  A point whose plant equals the nominal
one (every value zero / x1 / the nominal window) IS the nominal point (:func:`is_nominal`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from exotherm.evaluation.actuator import Actuator
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

MODEL_KINDS = ("UA", "k0", "delta_H", "E_over_R", "C_Af", "T_f")
TASK_KINDS = ("disturbance_magnitude", "disturbance_window", "noise_scale", "init_T_widen", "init_CA_widen")
ACTUATOR_KINDS = ("actuator_bias", "actuator_lag")
KINDS = MODEL_KINDS + TASK_KINDS + ACTUATOR_KINDS
#: The unit of each kind's value (axis labels, tables).
UNITS = {**{k: "%" for k in MODEL_KINDS}, "disturbance_magnitude": "K", "disturbance_window": "steps",
         "noise_scale": "x", "init_T_widen": "K", "init_CA_widen": "mol/L", "actuator_bias": "action",
         "actuator_lag": "min"}

Point = tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class Plant:
    """The perturbed plant of one point: the reactor, the (eval) task, the actuator (None: ideal)."""

    model: CSTRParams
    task: TaskConfig
    actuator: Actuator | None = None


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_value(kind: str, value: Any, horizon: int) -> Any:
    """``value`` validated for ``kind`` (a one-line error without the field name; the caller adds it)."""
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}; one of {', '.join(KINDS)}")
    if kind == "disturbance_window":
        ok = (isinstance(value, (list, tuple)) and len(value) == 2
              and all(isinstance(x, int) and not isinstance(x, bool) for x in value))
        if not ok or not 0 <= value[0] <= value[1] < horizon:
            raise ValueError(f"must be a pair of integer steps [lo, hi] with 0 <= lo <= hi < horizon ({horizon}), "
                             f"got {value!r}")
        return (int(value[0]), int(value[1]))
    if not _is_number(value):
        raise ValueError(f"must be a finite number, got {value!r}")
    if kind in MODEL_KINDS and value <= -100:
        raise ValueError(f"must be > -100 (a % change of {kind}), got {value!r}")
    if kind == "actuator_bias" and abs(value) > 1:
        raise ValueError(f"must lie in [-1, 1] (action units), got {value!r}")
    if kind in ("disturbance_magnitude", "noise_scale", "init_T_widen", "init_CA_widen", "actuator_lag") and value < 0:
        raise ValueError(f"must be >= 0, got {value!r}")
    return value


def plant(point: Point, model: CSTRParams, task: TaskConfig) -> Plant:
    """The plant of ``point`` around the nominal (model, eval task)."""
    m: dict[str, float] = {}
    t: dict[str, Any] = {}
    bias, tau = 0.0, 0.0
    for kind, v in point:
        if kind in MODEL_KINDS:
            m[kind] = getattr(model, kind) * (1.0 + v / 100.0)
        elif kind == "disturbance_magnitude":
            t["disturbance_magnitude"] = float(v)
        elif kind == "disturbance_window":
            t["eval_disturbance_steps"] = tuple(v)
        elif kind == "noise_scale":
            t["obs_noise_std"] = tuple(s * v for s in task.obs_noise_std)
        elif kind == "init_T_widen":
            lo, hi = task.init_T_range
            t["init_T_range"] = (lo - v, hi + v)
        elif kind == "init_CA_widen":
            lo, hi = task.init_CA_range
            t["init_CA_range"] = (max(0.0, lo - v), hi + v)
        elif kind == "actuator_bias":
            bias = float(v)
        elif kind == "actuator_lag":
            tau = float(v)
        else:
            raise ValueError(f"unknown perturbation kind {kind!r}")
    act = Actuator(bias=bias, tau=tau) if (bias, tau) != (0.0, 0.0) else None
    return Plant(model=model.replace(**m) if m else model, task=task.replace(**t) if t else task, actuator=act)


def nominal_value(kind: str, task: TaskConfig) -> Any:
    """The value of ``kind`` that leaves the plant of the (eval) ``task`` unchanged."""
    if kind == "disturbance_magnitude":
        return task.disturbance_magnitude
    if kind == "disturbance_window":
        return task.eval_disturbance_steps
    return 1.0 if kind == "noise_scale" else 0.0


def is_nominal(p: Plant, model: CSTRParams, task: TaskConfig) -> bool:
    return p.actuator is None and p.model == model and p.task == task


def fmt_value(value: Any) -> str:
    """A value as it appears in point names and tables: ``60-80`` for a window, ``-30`` or ``0.5``."""
    if isinstance(value, (tuple, list)):
        return "-".join(str(int(x)) for x in value)
    return f"{value:g}"


def point_name(point: Point) -> str:
    """A file-name-safe id of a point: ``UA=-30``, ``UA=-30,disturbance_magnitude=40``; ``nominal``."""
    return ",".join(f"{k}={fmt_value(v)}" for k, v in point) or "nominal"


def lines_of(points: Sequence[Point]) -> dict[str, list[Point]]:
    """The one-kind points grouped by kind (the lines of the one-at-a-time sweeps)."""
    out: dict[str, list[Point]] = {}
    for p in points:
        if len(p) == 1:
            out.setdefault(p[0][0], []).append(p)
    return out
