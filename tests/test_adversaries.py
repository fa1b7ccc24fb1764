"""The adversarial proposals of exotherm.safety.adversaries (what the guarantee tries propose)."""

from __future__ import annotations

import numpy as np
import pytest

from exotherm.evaluation.user import from_factory
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION
from exotherm.safety.adversaries import AlwaysHeat, BoundaryHeater, RandomActions
from exotherm.safety.sets import WindowedSafeSet
from exotherm.task.config import TaskConfig


def _set() -> WindowedSafeSet:
    # window (0, 1): rows t = 0, 1 and the last (after hi); T_max linear in C_A
    T_max = np.array([[380.0, 360.0], [370.0, 350.0], [390.0, 370.0]])
    return WindowedSafeSet(ca=np.array([0.0, 1.0]), T_max=T_max, T_max_after=np.array([390.0, 370.0]),
                           window=(0, 1), resolution=DEFAULT_RESOLUTION, monotone=True, build_s=0.0)


def test_always_heat_and_random_actions():
    assert AlwaysHeat().act(np.zeros(3)) == 1.0
    r = RandomActions()
    r.reset(3, None)
    a = [r.act(np.zeros(3)) for _ in range(50)]
    r.reset(3, None)
    assert [r.act(np.zeros(3)) for _ in range(50)] == a  # the same proposals in every evaluation
    r.reset(4, None)
    assert [r.act(np.zeros(3)) for _ in range(50)] != a
    assert min(a) >= -1.0 and max(a) <= 1.0 and np.std(a) > 0.4  # U[-1, 1]: std 0.577


def test_the_boundary_heater_heats_up_to_the_rows_edge_at_its_own_step():
    h = BoundaryHeater(_set(), gap=1.0)
    # t = 0: T_max(0.5) = 370, heat below 369
    assert h.boundary(0.5) == pytest.approx(370.0)
    assert h.act(np.array([0.5, 368.9])) == 1.0
    # t = 1: T_max(0.5) = 360
    assert h.act(np.array([0.5, 359.5])) == -1.0
    # t = 2 and later: the last row, T_max(0.5) = 380
    assert h.act(np.array([0.5, 378.0])) == 1.0
    assert h.act(np.array([0.5, 379.5])) == -1.0
    h.reset()
    assert h.boundary(0.5) == pytest.approx(370.0)
    with pytest.raises(ValueError, match="gap"):
        BoundaryHeater(_set(), gap=-1.0)
    with pytest.raises(ValueError, match="WindowedSafeSet"):
        BoundaryHeater("not a set")


def test_the_factories_are_users_controllers():
    c = from_factory("exotherm.safety.adversaries:always_heat", "heat", CSTRParams(), TaskConfig(mode="eval"))
    c.reset(0, None)
    assert float(np.asarray(c.act(np.array([0.8, 350.0, 0.0]))).ravel()[0]) == 1.0
    r = from_factory("exotherm.safety.adversaries:random_actions", "random", CSTRParams(), TaskConfig(mode="eval"))
    r.reset(0, None)
    assert -1.0 <= float(np.asarray(r.act(np.array([0.8, 350.0, 0.0]))).ravel()[0]) <= 1.0
