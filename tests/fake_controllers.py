"""Controllers for the NMPC and safety-filter tests (the reset/act interface of exotherm.control)."""

from __future__ import annotations


class ConstController:
    """Always the same normalised action (e.g. +1: a policy that always heats)."""

    observes_true_state = False

    def __init__(self, a):
        self.a = a

    def reset(self, **_):
        pass

    def act(self, obs):
        return self.a
