"""EnvParams as a pytree (issue 11): a batch of reactors in one compiled rollout, no recompilation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.envs import jax_env
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.model.params import CSTRParams
from exotherm.task import TaskConfig

TASK = TaskConfig(horizon=30, train_disturbance_steps=(10, 20))
VARIANTS = [
    EnvParams(CSTRParams(), TASK),
    EnvParams(CSTRParams(UA=3.5e4, k0=8.0e10), TASK.replace(disturbance_magnitude=35.0, obs_noise_std=(0.01, 1.0))),
    EnvParams(CSTRParams(delta_H=-4.0e4, E_over_R=8000.0, C_Af=1.2, T_f=340.0),
              TASK.replace(init_T_range=(330.0, 375.0), train_disturbance_steps=(3, 8))),
]


def _rollout(params: EnvParams, key):
    """30 steps of a fixed action sequence from a random reset (auto-reset on termination)."""
    env = CSTRJaxEnv()
    k0, k1 = jax.random.split(key)
    _, state = env.reset(k0, params)

    def body(s, x):
        k, a = x
        obs, s2, r, c, term, trunc, info = env.step(k, s, jnp.reshape(a, (1,)), params)
        return s2, jnp.stack([info["state"][0], info["state"][1], r, c, obs[1]])

    acts = jnp.sin(jnp.arange(30) / 7.0) * 0.8
    _, rows = jax.lax.scan(body, state, (jax.random.split(k1, 30), acts))
    return rows


def test_leaves_and_static_structure():
    leaves, tree = jax.tree_util.tree_flatten(EnvParams())
    assert len(leaves) == len(jax_env._MODEL_FIELDS) + sum(
        2 if isinstance(getattr(TaskConfig(), k), tuple) else 1 for k in jax_env.TRACED_TASK_FIELDS)
    back = jax.tree_util.tree_unflatten(tree, leaves)
    assert back == EnvParams()  # round trip of Python numbers: equal and hashable again
    assert hash(back) == hash(EnvParams())
    for k in ("horizon", "mode", "integrator", "dt", "observe_previous_action"):
        assert k in jax_env.STATIC_TASK_FIELDS
    assert tree != jax.tree_util.tree_structure(EnvParams(task=TaskConfig(horizon=61)))
    assert tree == jax.tree_util.tree_structure(EnvParams(CSTRParams(UA=1.0), TaskConfig(soft_limit=380.0)))


@pytest.mark.parametrize("x64", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_vmap_over_reactors_equals_each_reactor(x64):
    """float64: equal to 1e-9 relative; float32: XLA vectorises the batch with other roundings, which
    the unstable reactor amplifies to ~1e-2 K over 60 steps (measured), so T is checked to 0.05 K."""
    key = jax.random.PRNGKey(3)
    with jax.enable_x64(x64):
        batch = np.asarray(jax.jit(jax.vmap(_rollout, in_axes=(0, None)))(jax_env.stack(VARIANTS), key))
        singles = [np.asarray(jax.jit(_rollout)(p, key)) for p in VARIANTS]
        static = np.asarray(jax.jit(_rollout, static_argnums=0)(VARIANTS[1], key))
    for i, ref in enumerate(singles):
        if x64:
            np.testing.assert_allclose(batch[i], ref, rtol=1e-9, atol=1e-9)
        else:
            np.testing.assert_allclose(batch[i][:, 1], ref[:, 1], rtol=0, atol=0.05)
    # the reactors differ: the parameters really reached the plant, the task and the observation
    assert not np.allclose(singles[0][:, 1], singles[1][:, 1])
    assert not np.allclose(singles[0][:, 1], singles[2][:, 1])
    # and each equals the program with that reactor's numbers as constants, up to rounding
    np.testing.assert_allclose(singles[1][:, 1], static[:, 1], rtol=0, atol=1e-6 if x64 else 0.05)


@pytest.mark.slow  # 3-13 s from a cold JAX cache: keeps `make test` within 4 min
def test_no_recompilation_when_only_values_change():
    traces = []

    def counted(params, key):
        traces.append(1)  # runs once per trace
        return _rollout(params, key)

    fn = jax.jit(counted)
    key = jax.random.PRNGKey(0)
    for p in VARIANTS:
        fn(p, key).block_until_ready()
    assert len(traces) == 1
    fn(EnvParams(CSTRParams(), TASK.replace(horizon=61)), key)  # a static field: a new program
    assert len(traces) == 2


def test_stack_rejects_different_static_fields():
    with pytest.raises(ValueError, match="horizon"):
        jax_env.stack([EnvParams(), EnvParams(task=TaskConfig(horizon=10))])
    with pytest.raises(ValueError, match="at least one"):
        jax_env.stack([])
