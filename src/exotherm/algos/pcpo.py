"""PCPO (Yang et al. 2020; paper eq. 6): OmniSafe 0.5.0 ``omnisafe/algorithms/on_policy/second_order/pcpo.py``.

Once per epoch: one reward trust-region step projected onto the linearised cost
constraint (KL projection, :func:`exotherm.algos.trust_region.pcpo_direction`), a
backtracking line search of at most 200 candidates (cost and KL checks), then
``update_iters`` passes of critic minibatch steps.  See :mod:`exotherm.algos.trust_region`
and docs/algorithms.md (including OmniSafe's ``F x`` in place of ``F^-1 g``).
"""

from __future__ import annotations

from typing import Any

from exotherm.algos import common, trust_region

COLUMNS = trust_region.COLUMNS


def init(key: Any, cfg: Any, obs_dim: int, act_dim: int) -> common.AlgoState:
    return common.init_state(key, cfg, obs_dim, act_dim)


def update(key: Any, state: common.AlgoState, batch: common.Batch, cfg: Any):
    return trust_region.second_order_update(key, state, batch, cfg, "pcpo")
