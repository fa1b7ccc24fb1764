"""Controllers for the NMPC and safety-filter tests (the reset/act interface of exotherm.control), and
one episode on a pinned scenario through the protocol's Python rollout."""

from __future__ import annotations

import numpy as np


class ConstController:
    """Always the same normalised action (e.g. +1: a policy that always heats)."""

    observes_true_state = False

    def __init__(self, a):
        self.a = a

    def reset(self, *_, **__):
        pass

    def act(self, obs):
        return self.a


def as_controller(ctrl, name=None):
    """A protocol controller: ``ctrl`` itself if it has a name, else wrapped as a model-based controller."""
    from exotherm.evaluation.controllers import OBSERVES_MEASUREMENT, OBSERVES_STATE, ModelBasedController

    if hasattr(ctrl, "name"):
        return ctrl
    observes = OBSERVES_STATE if getattr(ctrl, "observes_true_state", False) else OBSERVES_MEASUREMENT
    return ModelBasedController(name or type(ctrl).__name__, ctrl, observes)


def run_episode(ctrl, ca0, T0, k, noise, params, task):
    """One episode of ``task.horizon`` steps from (ca0, T0) with the jump at step k: arrays (H,) per row key."""
    from exotherm.evaluation.protocol import rollout_python
    from exotherm.evaluation.scenarios import pinned_scenarios

    noise = np.asarray(noise)[: task.horizon + 1]
    rows = rollout_python(as_controller(ctrl), pinned_scenarios([ca0], [T0], [k], noise), params, task)
    return {key: v[0] for key, v in rows.items()}
