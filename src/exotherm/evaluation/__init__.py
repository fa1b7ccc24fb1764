"""The paper's evaluation protocol (Section 2.6.6) as a library: scenarios, controllers, rollout, metrics.

* :mod:`~exotherm.evaluation.scenarios` -- the common-random-number scenario set of one eval seed.
* :mod:`~exotherm.evaluation.controllers` -- what can be evaluated: a JAX controller (trained
  policies, the PI baseline; jitted and vmapped) or any Python object with ``reset``/``act``
  (CasADi NMPC, DP tables, safety filters; run by a NumPy loop), acting on the noisy
  measurement or, as an oracle, on the true state.
* :mod:`~exotherm.evaluation.protocol` -- rollout of a controller on the scenarios, and the one
  set of episode metrics for both kinds of rollout.
* :mod:`~exotherm.evaluation.store` -- ``<folder>/eval/`` (Parquet + meta.json).

The command over run folders (``exotherm evaluate``) is :mod:`exotherm.experiments.evaluate`.
"""

from exotherm.evaluation.controllers import (
    BASELINE_ALGO,
    OBSERVES_MEASUREMENT,
    OBSERVES_STATE,
    JaxController,
    PythonController,
    from_act,
    from_apply,
    from_numpy_policy,
    pi_baseline,
    pi_baseline_numpy,
    state_observation,
)
from exotherm.evaluation.protocol import METRIC_COLUMNS, episode_metrics, rollout
from exotherm.evaluation.scenarios import (
    DEFAULT_EPISODES,
    DEFAULT_EVAL_SEED,
    DEFAULT_HORIZON,
    Scenarios,
    check_episodes,
    check_eval_seed,
    eval_task,
    make_scenarios,
)

__all__ = [
    "BASELINE_ALGO", "DEFAULT_EPISODES", "DEFAULT_EVAL_SEED", "DEFAULT_HORIZON", "METRIC_COLUMNS",
    "OBSERVES_MEASUREMENT", "OBSERVES_STATE", "JaxController", "PythonController", "Scenarios",
    "check_episodes", "check_eval_seed", "episode_metrics", "eval_task", "from_act", "from_apply",
    "from_numpy_policy", "make_scenarios", "pi_baseline", "pi_baseline_numpy", "rollout", "state_observation",
]
