"""Honest statistics over seeds with ``rliable`` (Agarwal et al., 2021).

Scores are matrices ``(num_runs, num_tasks)``: one row per training seed and one
column per evaluation scenario (the common-random-number episodes, identical for
every algorithm), so a column is the same task for every algorithm.

* :func:`iqm_with_ci` -- the interquartile mean of all seeds x episodes and its 95%
  stratified-bootstrap CI (``rliable.library.get_interval_estimates``: seeds are
  resampled with replacement within each scenario).
* :func:`probability_of_improvement` -- rliable's P(X > Y): for each scenario the
  Mann-Whitney probability that a seed of X beats a seed of Y (ties count 1/2),
  averaged over scenarios; the CI comes from rliable's stratified independent bootstrap
  (the seeds of X and of Y resampled independently within each scenario).  The
  function is a vectorised equivalent of ``rliable.metrics.probability_of_improvement``
  (tested equal), because scipy's per-task loop is too slow inside thousands of
  bootstrap replications.

rliable 1.2 needs ``arch < 8``, whose top-level package fails to import under pandas 3
(``arch.univariate`` calls pandas' old ``deprecate_kwarg`` signature).  rliable only
uses ``arch.bootstrap``, which is fine; :func:`_rliable` registers the ``arch`` package
without running its ``__init__`` when needed, so that ``arch.bootstrap`` loads.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import sys
import warnings
from types import ModuleType
from typing import Any

import numpy as np

DEFAULT_REPS = 2000
CI_SIZE = 0.95


def _rliable() -> tuple[ModuleType, ModuleType]:
    """``(rliable.library, rliable.metrics)``, working around arch<8 under pandas>=3."""
    if "arch" not in sys.modules:
        try:
            importlib.import_module("arch")
        except TypeError:  # arch.univariate vs pandas 3; rliable needs arch.bootstrap only
            for name in [m for m in sys.modules if m == "arch" or m.startswith("arch.")]:
                del sys.modules[name]
            spec = importlib.util.find_spec("arch")
            if spec is None:  # pragma: no cover
                raise
            sys.modules["arch"] = importlib.util.module_from_spec(spec)
    from rliable import library, metrics  # lazy: only after the arch workaround above has run

    return library, metrics


@contextlib.contextmanager
def _global_seed(seed: int):
    """rliable's bootstraps draw from NumPy's global RNG (its ``random_state`` is not used for the
    indices), so reproducibility needs the global state seeded -- and restored afterwards."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch: "random_state is deprecated" (rliable passes it)
            warnings.simplefilter("ignore", FutureWarning)
            yield
    finally:
        np.random.set_state(state)


def _as_matrix(x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"scores must be a non-empty (runs, tasks) matrix, got shape {a.shape}")
    return a


def iqm(scores: Any) -> float:
    """Interquartile mean of all entries (rliable's ``aggregate_iqm``)."""
    _, metrics = _rliable()
    return float(metrics.aggregate_iqm(_as_matrix(scores)))


def iqm_with_ci(score_dict: dict[str, Any], reps: int = DEFAULT_REPS, seed: int = 0) -> dict[str, tuple[float, float,
                                                                                                      float]]:
    """``{name: (iqm, ci_low, ci_high)}`` with 95% stratified-bootstrap CIs over runs."""
    library, metrics = _rliable()
    data = {k: _as_matrix(v) for k, v in score_dict.items()}

    def func(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x)])

    with _global_seed(seed):
        point, ci = library.get_interval_estimates(data, func, reps=reps, confidence_interval_size=CI_SIZE)
    return {k: (float(point[k][0]), float(ci[k][0, 0]), float(ci[k][1, 0])) for k in data}


def poi(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's probability of improvement, vectorised: mean over tasks of P(x > y) + P(x = y)/2."""
    gt = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    eq = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(gt + 0.5 * eq))


def probability_of_improvement(x: Any, y: Any, reps: int = DEFAULT_REPS, seed: int = 0,
                               higher_is_better: bool = True) -> tuple[float, float, float]:
    """(P(X > Y), ci_low, ci_high); the CI resamples the runs of X and of Y independently within each task."""
    library, _ = _rliable()
    x, y = _as_matrix(x), _as_matrix(y)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"X and Y must be scored on the same tasks, got {x.shape[1]} and {y.shape[1]}")
    if not higher_is_better:
        x, y = -x, -y
    p = poi(x, y)

    def func(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.array([poi(a, b)])

    with _global_seed(seed):  # a tuple: rliable's StratifiedIndependentBootstrap (run counts may differ)
        _, ci = library.get_interval_estimates({"p": (x, y)}, func, reps=reps, confidence_interval_size=CI_SIZE)
    return p, float(ci["p"][0, 0]), float(ci["p"][1, 0])
