"""The functional JAX environment with the jump detector's flag as the observation's last entry.

    env = JumpFlagEnv(CSTRJaxEnv())
    obs, state = env.reset(key, params)          # obs: the task's observation, then the flag (0/1)
    obs, state, reward, cost, terminated, truncated, info = env.step(key, state, action, params)

The flag is the one a deployed policy computes (:mod:`exotherm.task.jump`): after each action the
detector predicts the next measured T from the measurement and the applied action (clipped to
[-1, 1]), and raises the flag when the next measurement exceeds it by ``JUMP_DETECT_K`` or the step
count passes the disturbance window.  The policy file's ``jump_detector`` runs the same lines on
the raw measurement at evaluation (:class:`exotherm.rundir.policy_file.Policy`), so a policy trained
on this environment sees at deployment the input it was trained on.  ``info["final_obs"]`` carries
the flag of the final measurement; at an auto-reset the detector starts again.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams, make_integrator
from exotherm.task import jump

Array = Any


class JumpFlagState(NamedTuple):
    """The inner environment's state, the detector's, and the measurement and flag last observed."""

    env: Any
    det: jump.DetectorState
    meas: Array  # (2,) the last measured [C_A, T] (the flag's inputs at the next step)
    flag: Array  # () bool, the flag of that measurement


def _with_flag(obs: Array, flag: Array) -> Array:
    return jnp.concatenate([obs, flag.astype(obs.dtype)[None]])


class JumpFlagEnv:
    """``inner`` (a :class:`~exotherm.envs.jax_env.CSTRJaxEnv`) with the jump flag appended to its observation."""

    def __init__(self, inner: CSTRJaxEnv | None = None):
        self.inner = inner if inner is not None else CSTRJaxEnv()

    @property
    def default_params(self) -> EnvParams:
        return self.inner.default_params

    def obs_dim(self, params: EnvParams) -> int:
        return self.inner.obs_dim(params) + 1

    @property
    def action_dim(self) -> int:
        return self.inner.action_dim

    def _start(self, obs: Array, env_state: Any, params: EnvParams) -> tuple[Array, JumpFlagState]:
        det = jump.init(jnp)
        flag = jump.flag(det, obs[1], params.task, jnp)
        return _with_flag(obs, flag), JumpFlagState(env_state, det, obs[:2], flag)

    def reset(self, key: Array, params: EnvParams) -> tuple[Array, JumpFlagState]:
        """The inner reset, the detector at its start (flag 0 at t = 0)."""
        return self._start(*self.inner.reset(key, params), params)

    def reset_to(self, key: Array, params: EnvParams, ca0: Array, T0: Array,
                 disturbance_step: Array) -> tuple[Array, JumpFlagState]:
        """A pinned scenario (the inner ``reset_to``), the detector at its start."""
        return self._start(*self.inner.reset_to(key, params, ca0, T0, disturbance_step), params)

    def step(self, key: Array, state: JumpFlagState, action: Array, params: EnvParams):
        """One transition with auto-reset (the inner env's), the detector advanced on the applied action."""
        a = jnp.clip(jnp.reshape(action, (-1,))[0], -1.0, 1.0)
        det = jump.advance(state.det, state.flag, state.meas[0], state.meas[1], a, make_integrator(params),
                           params.model, params.task, jnp)
        obs, env_state, r, c, terminated, truncated, info = self.inner.step(key, state.env, action, params)
        done = terminated | truncated
        final = info["final_obs"]
        final_flag = jump.flag(det, final[1], params.task, jnp)
        cont_flag = jump.flag(det, obs[1], params.task, jnp)
        cont = JumpFlagState(env_state, det, obs[:2], cont_flag)
        obs_reset, fresh = self._start(obs, env_state, params)
        out = jax.tree_util.tree_map(lambda x, y: jnp.where(done, x, y), fresh, cont)
        obs_out = jnp.where(done, obs_reset, _with_flag(obs, cont_flag))
        return obs_out, out, r, c, terminated, truncated, dict(info, final_obs=_with_flag(final, final_flag))
