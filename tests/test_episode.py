"""The one episode stepper (:mod:`exotherm.task.episode`): the same episode on every array module, the
freeze after the end, and the tallies.

The Gymnasium, vector and JAX envs, the protocol's two loops and the oracle's rollout all step through
it, so this test stands for the loop-against-loop equality tests of an option (the clock, the
termination cost) that each pair of loops used to need."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.model import integrators, scalar_math
from exotherm.model.params import CSTRParams
from exotherm.task import episode
from exotherm.task.config import TaskConfig
from exotherm.task.core import CSTRState

H = 40
X0, K = (0.8, 352.0), 20
OPTIONS = {
    "paper": TaskConfig(mode="eval", horizon=H),
    "clock": TaskConfig(mode="eval", horizon=H, observe_time=True),
    "clock, no a_prev": TaskConfig(mode="eval", horizon=H, observe_time=True, observe_previous_action=False),
    "train, ends": TaskConfig(mode="train", horizon=H, observe_time=True, termination_cost_rate=45.0,
                              termination_penalty=100.0),
}
FIELDS = ("obs", "reward", "cost", "terminated", "truncated", "counted", "ca", "T")


def _inputs(task):
    rng = np.random.default_rng(0)
    a = np.ones(H) if task.terminates_early else rng.uniform(-0.6, 0.2, H)  # full heating crosses T_hard
    return a, rng.standard_normal((H + 1, 2))


def _record(ep, out):
    return {"obs": ep.obs, "reward": out.reward, "cost": out.cost, "terminated": out.terminated,
            "truncated": out.truncated, "counted": out.counted, "ca": ep.state.ca, "T": ep.state.T}


def _python(task, xp, batch):
    """The episode on Python floats (``scalar_math``) or NumPy arrays of one reactor (``batch``)."""
    model = CSTRParams()
    integrate = integrators.make(task.integrator_spec, model, task.dt, "numpy" if batch else "scalar")
    wrap = (lambda x: np.array([x])) if batch else (lambda x: x)
    state = CSTRState(ca=wrap(X0[0]), T=wrap(X0[1]), prev_action=wrap(0.0), t=wrap(0), disturbance_step=wrap(K))
    actions, noise = _inputs(task)
    nz = (lambda k: noise[k][None]) if batch else (lambda k: noise[k])
    ep = episode.start(state, nz(0), task, xp, episode.observe_f32, alive=wrap(True))
    obs0, rows, tot = ep.obs, [], episode.Totals(wrap(0.0), wrap(0.0), wrap(0))
    for k in range(H):
        ep, out = episode.step(ep, wrap(actions[k]), nz(k + 1), integrate, model, task, xp, episode.observe_f32)
        tot = episode.tally(tot, out, xp)
        rows.append(_record(ep, out))
    rows = {f: np.array([np.reshape(r[f], np.shape(r[f])[batch:]) if batch else r[f] for r in rows]) for f in FIELDS}
    return np.asarray(obs0).reshape(-1), rows, tuple(np.reshape(x, ()) for x in tot)


def _jax(task):
    model = CSTRParams()
    integrate = integrators.make(task.integrator_spec, model, task.dt, "jax")
    actions, noise = _inputs(task)
    f = jnp.float64
    state = CSTRState(ca=jnp.asarray(X0[0], f), T=jnp.asarray(X0[1], f), prev_action=jnp.zeros((), f),
                      t=jnp.zeros((), jnp.int32), disturbance_step=jnp.asarray(K, jnp.int32))

    def run(actions, noise):
        ep = episode.start(state, noise[0], task, jnp, episode.observe_f32, alive=jnp.asarray(True))

        def body(c, x):
            ep, tot = c
            ep, out = episode.step(ep, x[0], x[1:], integrate, model, task, jnp, episode.observe_f32)
            return (ep, episode.tally(tot, out, jnp)), _record(ep, out)

        z = jnp.zeros((), f)
        (_, tot), rows = jax.lax.scan(body, (ep, episode.Totals(z, z, jnp.zeros((), jnp.int32))),
                                      jnp.column_stack([actions, noise[1:]]))
        return ep.obs, rows, tot

    obs0, rows, tot = jax.jit(run)(jnp.asarray(actions, f), jnp.asarray(noise, f))
    return np.asarray(obs0), {k: np.asarray(v) for k, v in rows.items()}, tuple(np.asarray(x) for x in tot)


@pytest.mark.parametrize("name", list(OPTIONS))
def test_one_stepper_same_episode_on_every_array_module(name):
    task = OPTIONS[name]
    with jax.enable_x64(True):
        runs = {"scalar": _python(task, scalar_math, False), "numpy": _python(task, np, True), "jax": _jax(task)}
    obs0, ref, ref_tot = runs["scalar"]
    assert obs0.shape == (task.obs_dim,) and ref["obs"].dtype == np.float32
    if task.observe_time:  # the clock is exact: 0 at reset, k / H after step k (frozen once the episode ended)
        assert obs0[-1] == 0.0
        n_live = int(ref["counted"].sum())
        want = np.minimum(np.arange(1, H + 1), n_live - 1 if ref["terminated"].any() else H) / H
        np.testing.assert_array_equal(ref["obs"][:, -1], want.astype(np.float32))
    for kind, (o0, rows, tot) in runs.items():
        np.testing.assert_allclose(o0, obs0, rtol=1e-6, err_msg=kind)
        for f in FIELDS:
            if ref[f].dtype == bool:
                np.testing.assert_array_equal(rows[f], ref[f], err_msg=f"{kind} {f}")
            if f == "obs" and task.observe_time:  # JAX divides t / H in float32 before the cast: to an ulp
                np.testing.assert_allclose(rows[f][:, -1], ref[f][:, -1], rtol=2e-7 if kind == "jax" else 0,
                                           atol=0, err_msg=f"{kind} clock")
            if ref[f].dtype != bool:
                np.testing.assert_allclose(rows[f], ref[f], rtol=1e-6 if f == "obs" else 1e-9, err_msg=f"{kind} {f}")
        np.testing.assert_allclose(tot, ref_tot, rtol=1e-9, err_msg=kind)


def test_freeze_after_the_end_and_tallies_count_live_steps_only():
    task = OPTIONS["train, ends"]
    _, rows, (R, C, L) = _python(task, scalar_math, False)
    end = int(np.argmax(rows["terminated"]))  # the step that crossed T_hard
    assert rows["terminated"][end] and 0 < end < H - 1
    assert rows["counted"][:end + 1].all() and not rows["counted"][end + 1:].any()
    for f in ("obs", "ca", "T"):  # the episode stays at its last live state and observation
        assert (rows[f][end:] == rows[f][end - 1]).all(), f
    assert L == end + 1 and R == pytest.approx(rows["reward"][:end + 1].sum(), rel=1e-12)
    assert C == pytest.approx(rows["cost"][:end + 1].sum(), rel=1e-12)
    assert rows["cost"][end] >= task.termination_cost_rate * (H - end - 1)  # the steps left are charged


def test_without_freeze_the_episode_goes_on_from_the_state_reached():
    task, model = OPTIONS["train, ends"], CSTRParams()
    integrate = integrators.make(task.integrator_spec, model, task.dt, "scalar")
    ep = episode.start(CSTRState(ca=0.5, T=395.0, prev_action=0.0, t=0, disturbance_step=K),
                       np.zeros(2), task, scalar_math)
    ep, out = episode.step(ep, 1.0, np.zeros(2), integrate, model, task, scalar_math, freeze=False)
    assert out.terminated and not ep.alive and ep.state == out.state and ep.state.T > task.hard_limit
    assert np.array_equal(ep.obs, out.obs)
