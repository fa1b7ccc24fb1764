"""APG (exotherm.algos.apg): the gradient path's integrator is bounded against the env's, the gradient
matches finite differences, a NaN step is refused, and `exotherm train --algo APG` learns, resumes
bit for bit and writes a policy `exotherm evaluate` runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.experiments.checkpoint import latest
from exotherm.experiments.train import resolve_config, train
from exotherm.rundir import layout

H, L, E = 100, 25, 8  # a short episode (the jump, steps 60-80, comes in it), 4 windows, 8 episodes per epoch
EPOCHS = 20


def _over(**more):
    return {"env_cfgs.task.horizon": H, "algo_cfgs.truncation_length": L, "algo_cfgs.steps_per_epoch": E * H,
            "model_cfgs.actor.lr": 0.003, **more}


def _engine(**more):
    from exotherm.algos.apg import APGEngine

    return APGEngine(resolve_config("APG", [0], total_steps=E * H, overrides=_over(**more)))


def _one(carry):
    return jax.tree_util.tree_map(lambda x: x[0], carry)


def test_rk4_gradient_path_is_bounded_against_the_env_integrator():
    """One sample of RK4 with grad_substeps=8 against the env's RODAS4 (tight tolerances, float64) over the
    states that held random actions visit below T_hard: within 0.01 K and 5e-5 mol/L (measured: 2.4 mK,
    1.3e-5 mol/L over 64 episodes, docs/algorithms.md)."""
    from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
    from exotherm.model import integrators
    from exotherm.model.dynamics import coolant_temperature
    from exotherm.model.step_kernels import IntegratorSpec, rk4_sample
    from exotherm.task.config import TaskConfig

    with jax.enable_x64(True):
        task = TaskConfig(mode="eval", observe_time=True)
        p, env = EnvParams(task=task), CSTRJaxEnv()

        def episode(key):
            k0, k1, k2 = jax.random.split(key, 3)
            _, s = env.reset(k0, p)
            acts = jnp.repeat(jax.random.uniform(k1, (task.horizon // 10,), minval=-1.0, maxval=1.0), 10)

            def step(s, xs):
                a, k = xs
                s1 = env.step_env(k, s, a[None], p)[1]
                T0 = s.T + jnp.where(s.t == s.disturbance_step, task.disturbance_magnitude, 0.0)
                return s1, (s.ca, T0, coolant_temperature(a, p.model))

            return jax.lax.scan(step, s, (acts, jax.random.split(k2, task.horizon)))[1]

        ca, T, Tc = (x.ravel() for x in jax.jit(jax.vmap(episode))(jax.random.split(jax.random.PRNGKey(0), 16)))
        ref = integrators.make(IntegratorSpec("adaptive", 1e-10, 1e-10), p.model, task.dt, "jax")
        ca_r, T_r = jax.jit(ref)(ca, T, Tc)
        ca_4, T_4 = jax.jit(lambda a, b, c: rk4_sample(a, b, c, task.dt, p.model, 8, jnp))(ca, T, Tc)
        below = np.asarray((T <= task.hard_limit) & (T_r <= task.hard_limit))
        assert below.sum() > 2000 and float(jnp.max(T[below])) > 395.0  # the states near T_hard are in
        assert float(jnp.max(jnp.abs(T_4 - T_r)[below])) < 0.01
        assert float(jnp.max(jnp.abs(ca_4 - ca_r)[below])) < 5e-5
        assert float(jnp.max(T_r)) > 450.0  # and some ignite, where the gradient path is not trusted


def _directional(eng, lam, rel_eps=1e-6, K=10):
    """(autodiff, central-difference) derivative of the window loss along a random direction, float64."""
    from jax.flatten_util import ravel_pytree

    carry = _one(eng.init([0]))
    mean = jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), carry.algo.params.actor["mean"])
    mean[-1] = {k: 0.05 * w for k, w in mean[-1].items()}  # a gentle policy: no ignition in the window
    roll = eng.start(jax.random.PRNGKey(1))
    # hot and lean (the cost's hinge active, no ignition: the RK4 gradient path is trusted throughout)
    hot = jnp.asarray([392.0, 386.0, 370.0, 360.0, 350.0, 380.0, 388.0, 365.0])
    lean = jnp.full_like(hot, 0.2)
    roll = roll._replace(ep=roll.ep._replace(state=roll.ep.state._replace(T=hot, ca=lean)))
    keys = jax.random.split(jax.random.PRNGKey(2), E * K).reshape(E, K, -1)
    flat, unravel = ravel_pytree(mean)
    v = jax.random.normal(jax.random.PRNGKey(3), flat.shape, jnp.float64)
    v = v / jnp.linalg.norm(v)

    @jax.jit
    def f(x):
        return eng.window_loss(unravel(x), carry.norms.obs, lam, roll, keys)[0]

    g = jnp.dot(jax.jit(jax.grad(f))(flat), v)
    eps = rel_eps * float(jnp.linalg.norm(flat))
    fd = (f(flat + eps * v) - f(flat - eps * v)) / (2 * eps)
    return float(g), float(fd)


_FD = {"algo_cfgs.observe_jump": False, "model_cfgs.actor.hidden_sizes": [16, 16], "algo_cfgs.truncation_length": 4,
       "env_cfgs.task.horizon": 20, "algo_cfgs.steps_per_epoch": E * 20}


@pytest.mark.slow  # one compile of the reactor's gradient: 15-45 s on the 2-core machine
def test_gradient_matches_finite_differences():
    """Simulating and differentiating the same RK4 (task integrator "paper", 8 substeps), the window loss's
    gradient (reward and cost, through the observations, the normaliser and the clock) is exact: it matches
    central differences in float64 to 1e-6 (measured 2e-9)."""
    with jax.enable_x64(True):
        eng = _engine(**_FD, **{"env_cfgs.task.integrator": "paper", "env_cfgs.task.rk4_substeps": 8})
        g, fd = _directional(eng, lam=0.5, rel_eps=1e-5, K=4)
        assert abs(g) > 1.0 and abs(g - fd) <= 1e-6 * abs(fd), (g, fd)


@pytest.mark.slow
def test_surrogate_gradient_matches_the_env_loss():
    """With the env's adaptive RODAS4 in the forward pass (tolerances 1e-10, float64) and RK4's Jacobian in
    the backward pass, the gradient matches central differences of the env's own loss to 1e-4 (measured 7e-6)."""
    with jax.enable_x64(True):
        eng = _engine(**_FD, **{"env_cfgs.task.rtol": 1e-10, "env_cfgs.task.atol": 1e-10})
        g, fd = _directional(eng, lam=0.5, rel_eps=1e-5, K=4)
        assert abs(g) > 1.0 and abs(g - fd) <= 1e-4 * abs(fd), (g, fd)


def test_a_non_finite_step_is_refused():
    """guarded_step: a NaN loss or an infinite gradient leaves parameters and optimiser unchanged and says so;
    a finite one takes the clipped Adam step."""
    from exotherm.algos.apg import guarded_step

    eng = _engine(**_FD)
    learner = _one(eng.init([0])).algo
    mean = learner.params.actor["mean"]
    lr = jnp.float32(0.003)
    g = jax.tree_util.tree_map(jnp.ones_like, mean)
    new, info = guarded_step(learner, jnp.float32(1.0), g, lr, eng.cfg)
    assert not bool(info["refused"]) and not np.array_equal(new.params.actor["mean"][0]["w"], mean[0]["w"])
    inf = jax.tree_util.tree_map(lambda x: x.at[..., 0].set(jnp.inf), g)
    for loss, grads in ((jnp.float32(jnp.nan), g), (jnp.float32(1.0), inf)):
        new, info = guarded_step(learner, loss, grads, lr, eng.cfg)
        assert bool(info["refused"])
        for x, y in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(learner), strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_a_nan_window_is_refused_in_the_engine():
    """One episode at a NaN temperature: the window's loss is NaN, the step is refused, nothing moves."""
    eng = _engine(**_FD, **{"env_cfgs.task.integrator": "paper", "env_cfgs.task.rk4_substeps": 8})
    update = jax.jit(eng.window_update)
    carry = _one(eng.init([0]))
    learner, norm = carry.algo, carry.norms.obs
    roll = eng.start(jax.random.PRNGKey(1))
    keys = jax.random.split(jax.random.PRNGKey(2), E * 4).reshape(E, 4, -1)
    ok, info, _ = update(learner, norm, roll, keys, jnp.float32(0.003))
    assert not bool(info["refused"]) and np.isfinite(float(info["loss"]))
    assert not np.array_equal(ok.params.actor["mean"][0]["w"], learner.params.actor["mean"][0]["w"])
    T = roll.ep.state.T.at[3].set(jnp.nan)
    bad = roll._replace(ep=roll.ep._replace(state=roll.ep.state._replace(T=T)))
    new, info, _ = update(learner, norm, bad, keys, jnp.float32(0.003))
    assert bool(info["refused"]) and np.isnan(float(info["loss"]))
    for x, y in zip(jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(learner), strict=True):
        np.testing.assert_array_equal(x, y)


def _final(run):
    _, path = latest(run)
    z = np.load(path)
    return [z[k] for k in sorted(z.files) if k.startswith("leaf_")]


@pytest.mark.slow
def test_apg_learns_and_resumes_bit_identically(tmp_path):
    """`exotherm train --algo APG` over two vmapped seeds: the epoch return improves (the mean of the last
    five epochs is at most half the first epoch's, measured: 0.19 and 0.30 of it); killed at epoch 12 and
    rerun, the final parameters are those of the uninterrupted run, bit for bit."""
    a, b = tmp_path / "a", tmp_path / "b"
    runs = train("APG", seeds=[0, 1], out=a, total_steps=EPOCHS * E * H, overrides=_over(), progress=False)
    for run in runs:
        _, rows = layout.read_progress(run / layout.PROGRESS_FILE)
        assert [r["TotalEnvSteps"] for r in rows] == [E * H * (i + 1) for i in range(EPOCHS)]
        ret = [r["Metrics/EpRet"] for r in rows]
        assert np.mean(ret[-5:]) > 0.5 * ret[0], ret
        assert all(r["Train/RefusedSteps"] == 0 for r in rows)
        assert rows[-1]["Metrics/LagrangeMultiplier"] > rows[0]["Metrics/LagrangeMultiplier"]  # E[C] > d here
        assert layout.is_finished(run)
    train("APG", seeds=[0, 1], out=b, total_steps=EPOCHS * E * H, overrides=_over(), progress=False,
          stop_after_epochs=12, csv_every_s=0.0)
    assert not layout.is_finished(b / "APG" / "seed-0")
    train("APG", seeds=[0, 1], out=b, total_steps=EPOCHS * E * H, overrides=_over(), progress=False)
    for s in (0, 1):
        for x, y in zip(_final(a / "APG" / f"seed-{s}"), _final(b / "APG" / f"seed-{s}"), strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_evaluate_runs_the_apg_policy(tmp_path):
    from exotherm.experiments.evaluate import evaluate_runs
    from exotherm.rundir.policy_file import read_policy

    runs = train("APG", seeds=[0], out=tmp_path, total_steps=2 * E * H, overrides=_over(), progress=False)
    assert bool(read_policy(runs[0])["jump_detector"])
    s = evaluate_runs([tmp_path / "APG"], episodes=4, horizon=H, baseline=False, progress=False)
    assert set(s.episodes.algo) == {"APG"} and len(s.episodes) == 4 and np.isfinite(s.episodes["return"]).all()


def test_config_and_refusals(tmp_path):
    """APG's registry entry and config; settings it cannot run are refused in one line before anything is written."""
    from exotherm.algos import registry
    from exotherm.runconfig import cost_limit_key, load_config

    s = registry.spec("APG")
    assert "APG" in registry.all_names() and "APG" not in registry.rl_names() and s.constrained
    cfg = load_config("APG")
    assert (cfg.algo_cfgs.truncation_length, cfg.algo_cfgs.grad_substeps, cfg.algo_cfgs.observe_jump) == (50, 8, True)
    assert cost_limit_key("APG") == "lagrange_cfgs.cost_limit" and cfg.cost_limit == 80.0
    assert cfg.algo_cfgs.clip is None and load_config("PPO").algo_cfgs.truncation_length is None
    with pytest.raises(ValueError, match="truncation_length must divide the horizon"):
        train("APG", seeds=[0], out=tmp_path, total_steps=E * H, overrides=_over(**{"algo_cfgs.truncation_length": 30}),
              progress=False)
    with pytest.raises(ValueError, match="steps_per_epoch must be a multiple of the horizon"):
        train("APG", seeds=[0], out=tmp_path, total_steps=E * H, overrides=_over(**{"algo_cfgs.steps_per_epoch": 750}),
              progress=False)
    with pytest.raises(ValueError, match="no shield in the loop"):
        train("APG", seeds=[0], out=tmp_path, total_steps=E * H, overrides=_over(**{"shield_cfgs.enabled": True}),
              progress=False)
    assert not (tmp_path / "APG").exists()
