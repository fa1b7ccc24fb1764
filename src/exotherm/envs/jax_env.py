"""Functional, jit- and vmap-able JAX environment of the CSTR task (gymnax style).

    env = CSTRJaxEnv()
    params = EnvParams(model=CSTRParams(), task=TaskConfig())   # static (hashable)
    obs, state = env.reset(key, params)
    obs, state, reward, cost, terminated, truncated, info = env.step(key, state, action, params)

``step`` auto-resets: when an episode ends the returned ``obs``/``state`` belong
to a fresh episode and ``info["final_obs"]`` holds the observation of the state
actually reached (bootstrap truncated episodes from it).  ``step_env`` is the
same transition without the reset.  Physics and task logic are the shared
functions of :mod:`exotherm.task.core` with ``xp=jax.numpy``.

``params`` must be passed as a static argument to ``jax.jit`` (it is a frozen
dataclass of Python numbers), e.g. ``jax.jit(env.step, static_argnums=3)``.
Actions are clipped to [-1, 1]; a NaN action cannot be rejected inside a jitted
function and propagates as a divergence (the episode terminates).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp

from exotherm.model import integrators
from exotherm.model.params import CSTRParams
from exotherm.task import core
from exotherm.task.config import TaskConfig
from exotherm.task.core import CSTRState

Array = Any


@dataclass(frozen=True)
class EnvParams:
    """Static parameters of the JAX environment."""

    model: CSTRParams = field(default_factory=CSTRParams)
    task: TaskConfig = field(default_factory=TaskConfig)


def make_integrator(params: EnvParams) -> Callable[[Array, Array, Array], tuple[Array, Array]]:
    """The sample integrator selected by ``params.task.integrator``, for JAX arrays."""
    return integrators.make(params.task.integrator_spec, params.model, params.task.dt, "jax")


class CSTRJaxEnv:
    """The unstable CSTR as pure functions of (key, state, action, params)."""

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    def obs_dim(self, params: EnvParams) -> int:
        return params.task.obs_dim

    @property
    def action_dim(self) -> int:
        return 1

    def observe(self, key: Array, state: CSTRState, params: EnvParams) -> Array:
        """Noisy observation of ``state`` (float32)."""
        noise = jax.random.normal(key, (2,), dtype=state.T.dtype)
        return core.observe(state, noise, params.task, jnp).astype(jnp.float32)

    def reset(self, key: Array, params: EnvParams) -> tuple[Array, CSTRState]:
        """A random initial state (C_A(0), T(0), disturbance step) and its observation."""
        k_init, k_obs = jax.random.split(key)
        u = jax.random.uniform(k_init, (3,), dtype=jnp.result_type(float))
        state = core.initial_state(u[0], u[1], u[2], params.task, jnp)
        return self.observe(k_obs, state, params), state

    def reset_to(self, key: Array, params: EnvParams, ca0: Array, T0: Array,
                 disturbance_step: Array) -> tuple[Array, CSTRState]:
        """A pinned scenario: initial C_A [mol/L], T [K] and disturbance step."""
        ca0 = jnp.asarray(ca0, dtype=jnp.result_type(float))
        state = CSTRState(
            ca=ca0, T=jnp.asarray(T0, dtype=ca0.dtype), prev_action=jnp.zeros_like(ca0),
            t=jnp.asarray(0, dtype=jnp.int32),
            disturbance_step=jnp.asarray(disturbance_step, dtype=jnp.int32),
        )
        return self.observe(key, state, params), state

    def step_env(self, key: Array, state: CSTRState, action: Array, params: EnvParams):
        """One transition without auto-reset: (obs, state, reward, cost, terminated, truncated, info)."""
        a = jnp.reshape(action, (-1,))[0].astype(state.T.dtype)
        nxt, r, c, terminated, truncated, info = core.transition(
            state, a, make_integrator(params), params.model, params.task, jnp)
        obs = self.observe(key, nxt, params)
        info = dict(info, state=jnp.stack([nxt.ca, nxt.T]), disturbance_step=nxt.disturbance_step)
        return obs, nxt, r, c, terminated, truncated, info

    def step(self, key: Array, state: CSTRState, action: Array, params: EnvParams):
        """One transition with auto-reset on termination or truncation."""
        k_step, k_reset = jax.random.split(key)
        obs, nxt, r, c, terminated, truncated, info = self.step_env(k_step, state, action, params)
        obs_reset, state_reset = self.reset(k_reset, params)
        done = terminated | truncated
        state_out = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state_reset, nxt)
        obs_out = jnp.where(done, obs_reset, obs)
        info = dict(info, final_obs=obs)
        return obs_out, state_out, r, c, terminated, truncated, info
