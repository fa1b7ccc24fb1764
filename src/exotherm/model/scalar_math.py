"""An array-module namespace for plain Python floats.

The equations (``model.dynamics``, ``model.integrators``, ``task.core``) are
written once against an array module ``xp``.  NumPy on 0-d values costs about a
microsecond per operation; this namespace runs the same code on Python floats
at a few tens of nanoseconds, which is what makes one Gymnasium env step cost
microseconds.  Only the functions those modules use are provided, with NumPy's
semantics for finite inputs; ``exp`` saturates to ``inf`` instead of raising.
"""

from __future__ import annotations

import math

import numpy as np

inf = math.inf
nan = math.nan
sqrt = math.sqrt
isfinite = math.isfinite
floor = math.floor
abs = abs  # noqa: A001 (the builtin, exported under NumPy's name)


def exp(x: float) -> float:
    return math.exp(x) if x < 709.0 else math.inf


def where(cond: bool, a, b):
    return a if cond else b


def maximum(a: float, b: float) -> float:
    return a if a >= b else b


def minimum(a: float, b: float) -> float:
    return a if a <= b else b


def clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def logical_not(x: bool) -> bool:
    return not x


def stack(cols, axis: int = -1) -> np.ndarray:
    return np.array(cols, dtype=np.float64)
