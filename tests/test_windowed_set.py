"""The window-aware safe set S_t(jumped) of the oracle (oracle/viability.windowed_set, robust_set.windowed)."""

from __future__ import annotations

import numpy as np
import pytest

from exotherm.model.params import CSTRParams
from exotherm.oracle import robust_set as rs
from exotherm.oracle.grid import Resolution
from exotherm.oracle.viability import known_jump_viability
from exotherm.task.config import TaskConfig

P = CSTRParams()
SMALL = Resolution(n_ca=11, dT=4.0, dT_hot=10.0, n_actions=9)  # seconds to build
TASK = TaskConfig(mode="eval", horizon=60, eval_disturbance_steps=(20, 30))


@pytest.fixture
def cache(monkeypatch, tmp_path):
    monkeypatch.setenv(rs.CACHE_ENV, str(tmp_path / "oracle"))
    rs.clear_memory()
    yield tmp_path / "oracle"
    rs.clear_memory()


def test_inside_the_window_it_is_the_robust_set_and_before_it_contains_it(cache):
    W = rs.windowed(P, TASK, SMALL)
    v = rs.viability(P, TASK, SMALL)
    lo, hi = W.window
    assert (lo, hi) == (20, 30) and W.w0.shape == (hi + 2, v.w0.size)
    robust = v.w0 >= 0
    for t in range(lo, hi + 1):
        np.testing.assert_array_equal(W.margin(t, False) >= 0, robust, err_msg=f"t = {t}")
    for t in range(lo):
        assert np.all((W.margin(t, False) >= 0) >= robust), t
    assert (W.margin(0, False) >= 0).sum() > robust.sum()  # the clock frees states before the window
    sets = W.w0[: hi + 1] >= 0
    assert np.all(sets[1:] <= sets[:-1])  # S_{t+1} within S_t: the set only shrinks as the window comes
    for t in (hi + 1, hi + 7, 10_000):  # the jump has come by hi: the no-jump viable set
        np.testing.assert_array_equal(W.margin(t, False), v.w1)
    np.testing.assert_array_equal(W.margin(3, True), v.w1)
    with pytest.raises(ValueError, match="t must be a step"):
        W.row(-1)


def test_a_state_inside_s0_is_saveable_for_every_jump_step_of_the_window(cache):
    """No policy that does not know the step keeps more margin than one told the step (the known-jump
    viability that decides which protocol scenarios are saveable): S_0 lies inside every step's saveable set."""
    W = rs.windowed(P, TASK, SMALL)
    lo, hi = W.window
    known = known_jump_viability(rs.eval_tables(P, TASK, SMALL), list(range(lo, hi + 1)))
    assert np.all(W.w0[0] <= known.min(axis=0) + 1e-3)
    inside = W.w0[0] >= 0
    assert inside.any() and np.all(known[:, inside] >= -1e-3)
    # ... and the robust (time-blind) set is not all of what can be saved: the clock is worth something
    assert ((known.min(axis=0) >= 0) & ~(rs.viability(P, TASK, SMALL).w0 >= 0)).any()


def test_the_window_is_the_tasks_own_mode_and_part_of_the_cache_key(cache):
    train = TASK.replace(mode="train", train_disturbance_steps=(10, 15))
    Wt, We = rs.windowed(P, train, SMALL), rs.windowed(P, TASK, SMALL)
    assert Wt.window == (10, 15) and We.window == (20, 30)
    assert Wt.w0.shape[0] == 17 and We.w0.shape[0] == 32
    assert len(list(cache.glob("windowed-*.npz"))) == 2
    rs.clear_memory()
    again = rs.windowed(P, TASK, SMALL)  # from disk, bit for bit
    for a, b in ((again.w0, We.w0), (again.w1, We.w1), (again.T_max, We.T_max)):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    with pytest.raises(ValueError, match="must end before the horizon"):
        rs.windowed(P, TASK.replace(horizon=30), SMALL)


def test_heating_kept_inside_s_t_by_the_shield_stays_below_t_hard_from_s_0(cache):
    """a = +1 behind the window-aware shield (true state: no noise, the DP's own grid), from grid states of
    S_0 and each jump step of the window: T <= T_hard throughout; the time-blind shield holds it colder."""
    import jax.numpy as jnp

    from exotherm.evaluation.avoidable import scenario_margins
    from exotherm.evaluation.controllers import from_act, shielded
    from exotherm.evaluation.protocol import rollout
    from exotherm.evaluation.scenarios import pinned_scenarios
    from exotherm.safety.shield import Shield, build_shield

    W = rs.windowed(P, TASK, SMALL)
    grid = rs.eval_tables(P, TASK, SMALL).grid
    inside = (W.w0[0] >= 1.0).reshape(grid.shape)
    cols = [i for i in (3, 5, 7) if inside[i].any()]
    starts = [(grid.ca[i], grid.T[np.flatnonzero(inside[i])[-1]]) for i in cols]  # the hottest state of S_0 there
    ks = [20, 25, 30]
    ca0 = [c for c, _ in starts for _ in ks]
    T0 = [t for _, t in starts for _ in ks]
    sc = pinned_scenarios(ca0, T0, ks * len(starts), np.zeros((len(ca0), TASK.horizon + 1, 2)))
    assert np.all(scenario_margins(sc, P, TASK, SMALL) >= 0)  # S_0 is saveable for every step of the window
    heat = from_act("heat", lambda obs: jnp.ones((obs.shape[0], 1), jnp.float32))
    rows = {}
    for which in ("windowed", "robust"):
        table = build_shield(P, TASK, 1.0, SMALL, safe_set=which)
        assert table.a_max.shape[0] == (W.window[1] + 3 if which == "windowed" else 2)
        rows[which] = rollout(shielded(heat, Shield(P, TASK, sigmas=0.0), table.data()), sc, P, TASK)
    assert rows["windowed"]["T"].max() <= TASK.hard_limit, rows["windowed"]["T"].max(axis=1)
    assert rows["robust"]["T"].max() <= TASK.hard_limit
    before = slice(0, W.window[0])
    assert rows["windowed"]["T"][:, before].mean() > rows["robust"]["T"][:, before].mean() + 1.0
