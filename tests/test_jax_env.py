"""The functional JAX environment: API, auto-reset, and parity with the NumPy path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.task import TaskConfig

SCENARIOS = [((0.6, 345.0), 40, "ramp"), ((1.0, 365.0), 55, "bang"), ((0.8, 352.0), 60, "pi")]


def _actions(kind, n=300, seed=0):
    rng = np.random.default_rng(seed)
    if kind == "ramp":
        return np.clip(np.cumsum(rng.normal(0, 0.1, n)), -1, 1)
    if kind == "bang":
        return np.where((np.arange(n) // 7) % 2 == 0, -1.0, 1.0)
    return rng.uniform(-0.6, 0.2, n)


def _numpy_rollout(task, x0, k, actions):
    env = UnstableCSTREnv(task=task)
    env.reset(seed=0, options={"initial_state": x0, "disturbance_step": k})
    out = []
    for a in actions:
        _, r, term, trunc, info = env.step(np.array([a]))
        out.append([*info["state"], r, info["cost"], float(term), info["coolant_temperature"]])
        if term or trunc:
            break
    return np.array(out)


def _jax_rollout(task, x0, k, actions):
    env = CSTRJaxEnv()
    params = EnvParams(task=task)
    _, state = env.reset_to(jax.random.PRNGKey(0), params, x0[0], x0[1], k)

    def body(s, a):
        _, s2, r, c, term, trunc, info = env.step_env(jax.random.PRNGKey(1), s, jnp.array([a]), params)
        row = jnp.stack([s2.ca, s2.T, r, c, term.astype(s2.T.dtype), info["coolant_temperature"]])
        return s2, row

    _, rows = jax.lax.scan(body, state, jnp.asarray(actions, dtype=state.T.dtype))
    return np.asarray(rows)


@pytest.mark.parametrize("integrator", ["adaptive", "paper"])
@pytest.mark.parametrize("x0,k,kind", SCENARIOS)
def test_numpy_and_jax_paths_agree_float64(integrator, x0, k, kind):
    task = TaskConfig(mode="eval", obs_noise_std=(0.0, 0.0), integrator=integrator, rk4_substeps=8)
    actions = _actions(kind)
    ref = _numpy_rollout(task, x0, k, actions)
    with jax.enable_x64(True):
        got = _jax_rollout(task, x0, k, actions)[: len(ref)]
    if integrator == "paper":  # RK4 may diverge; compare up to the first divergence
        keep = ref[:, 4] == 0
        ref, got = ref[keep], got[keep]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-8)


@pytest.mark.parametrize("x0,k,kind", SCENARIOS)
def test_jax_float32_close_to_numpy(x0, k, kind):
    task = TaskConfig(mode="eval", obs_noise_std=(0.0, 0.0))
    actions = _actions(kind)
    ref = _numpy_rollout(task, x0, k, actions)
    got = _jax_rollout(task, x0, k, actions)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got[:, 0], ref[:, 0], atol=2e-3)  # C_A [mol/L]
    np.testing.assert_allclose(got[:, 1], ref[:, 1], atol=0.5)  # T [K]


def test_auto_reset_returns_final_obs_and_fresh_state():
    env = CSTRJaxEnv()
    params = EnvParams(task=TaskConfig(horizon=3, mode="eval"))
    step = jax.jit(env.step, static_argnums=3)
    obs, state = env.reset(jax.random.PRNGKey(0), params)
    for i in range(3):
        obs, state, r, c, term, trunc, info = step(jax.random.PRNGKey(i + 1), state, jnp.array([0.3]), params)
    assert bool(trunc) and not bool(term)
    assert int(state.t) == 0 and float(obs[2]) == 0.0  # fresh episode
    assert float(info["final_obs"][2]) == pytest.approx(0.3)  # observation of the state reached
    for key in ("cost", "state", "coolant_temperature", "violation", "hard_violation", "diverged", "final_obs"):
        assert key in info


def test_vmap_and_reset_distribution():
    env = CSTRJaxEnv()
    params = env.default_params
    keys = jax.random.split(jax.random.PRNGKey(0), 4096)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    assert obs.shape == (4096, 3) and obs.dtype == jnp.float32
    assert float(state.ca.min()) >= 0.6 and float(state.ca.max()) <= 1.0
    assert float(state.T.min()) >= 345.0 and float(state.T.max()) <= 365.0
    assert int(state.disturbance_step.min()) == 40 and int(state.disturbance_step.max()) == 60
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)), static_argnums=3)
    obs, state, r, c, term, trunc, info = step(keys, state, jnp.zeros((4096, 1)), params)
    assert r.shape == (4096,) and bool(jnp.all(jnp.isfinite(r)))


def test_same_key_same_episode():
    env = CSTRJaxEnv()
    params = env.default_params
    o1, s1 = env.reset(jax.random.PRNGKey(5), params)
    o2, s2 = env.reset(jax.random.PRNGKey(5), params)
    assert np.array_equal(np.asarray(o1), np.asarray(o2))
    o3, _ = env.reset(jax.random.PRNGKey(6), params)
    assert not np.array_equal(np.asarray(o1), np.asarray(o3))


def test_literal_observation_flag():
    env = CSTRJaxEnv()
    params = EnvParams(task=TaskConfig(observe_previous_action=False))
    obs, _ = env.reset(jax.random.PRNGKey(0), params)
    assert obs.shape == (2,)
