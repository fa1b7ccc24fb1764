"""CPO (Achiam et al. 2017): OmniSafe 0.5.0 ``omnisafe/algorithms/on_policy/second_order/cpo.py``.

Once per epoch: one trust-region actor step from the CPO dual solution
(:func:`exotherm.algos.trust_region.cpo_direction`, five feasibility cases), a backtracking
line search of at most 20 candidates (reward check only in cases 2-4), then
``update_iters`` passes of critic minibatch steps.  See :mod:`exotherm.algos.trust_region`
and docs/algorithms.md.
"""

from __future__ import annotations

from typing import Any

from exotherm.algos import common, trust_region

COLUMNS = trust_region.COLUMNS


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim)


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    return trust_region.second_order_update(key, state, batch, cfg, "cpo")
