"""Functional, jit- and vmap-able JAX environment of the CSTR task (gymnax style).

    env = CSTRJaxEnv()
    params = EnvParams(model=CSTRParams(), task=TaskConfig())   # a pytree (and hashable)
    obs, state = env.reset(key, params)
    obs, state, reward, cost, terminated, truncated, info = env.step(key, state, action, params)

``step`` auto-resets: when an episode ends the returned ``obs``/``state`` belong
to a fresh episode and ``info["final_obs"]`` holds the observation of the state
actually reached (bootstrap truncated episodes from it).  ``step_env`` is the
same transition without the reset.  Physics and task logic are the shared
functions of :mod:`exotherm.task.core` with ``xp=jax.numpy``.

``params`` is a pytree (gymnax's ``EnvParams`` idea): its leaves are every field of the
reactor (:class:`~exotherm.model.params.CSTRParams`) and the task's numbers that change no
shape and no control flow (:data:`TRACED_TASK_FIELDS`: limits, setpoints, weights, noise,
initial ranges, disturbance size and window); the rest of the task (:data:`STATIC_TASK_FIELDS`:
mode, horizon, sample time, integrator settings, observation layout) is static structure.
Passed as an ordinary argument of ``jax.jit``, a batch of reactors with different parameters
runs in one compiled function (``vmap`` over :func:`stack`), and changing only parameter values
never recompiles.  Passed as a static argument (``jax.jit(env.step, static_argnums=3)``; it is a
frozen, hashable dataclass of Python numbers), its numbers are constants of the program: the
training engine does that, so its programs are those of a static ``EnvParams``.
Actions are clipped to [-1, 1]; a NaN action cannot be rejected inside a jitted
function and propagates as a divergence (the episode terminates).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp

from exotherm.model import integrators
from exotherm.model.params import CSTRParams
from exotherm.task import core, episode
from exotherm.task.config import TaskConfig
from exotherm.task.core import CSTRState

Array = Any


#: Task fields that are static structure: they change shapes (horizon, observation layout) or
#: control flow (mode, integrator and its step control, the termination-cost branch), or are
#: sample-time constants of the integrator loop (dt, tolerances).
STATIC_TASK_FIELDS = ("mode", "dt", "horizon", "integrator", "rk4_substeps", "rtol", "atol",
                      "termination_cost_rate", "observe_previous_action", "observe_time")
#: Task fields that are pytree leaves (pairs count as two leaves).
TRACED_TASK_FIELDS = tuple(f.name for f in dataclasses.fields(TaskConfig) if f.name not in STATIC_TASK_FIELDS)
_MODEL_FIELDS = tuple(f.name for f in dataclasses.fields(CSTRParams))


@dataclass(frozen=True)
class EnvParams:
    """Parameters of the JAX environment: a pytree whose leaves are the reactor's constants and the
    task's :data:`TRACED_TASK_FIELDS` (see the module docstring); hashable while they are numbers."""

    model: CSTRParams = field(default_factory=CSTRParams)
    task: TaskConfig = field(default_factory=TaskConfig)


def _unchecked(cls: type, values: dict[str, Any]) -> Any:
    """An instance of the frozen dataclass ``cls`` holding ``values`` (arrays, tracers) without
    ``__post_init__``'s validation, which needs Python numbers (the values were validated before
    they were flattened)."""
    obj = object.__new__(cls)
    for k, v in values.items():
        object.__setattr__(obj, k, v)
    return obj


def _flatten(p: EnvParams) -> tuple[tuple, tuple]:
    task = [getattr(p.task, k) for k in TRACED_TASK_FIELDS]
    widths = tuple(len(v) if isinstance(v, tuple) else None for v in task)
    leaves = [getattr(p.model, k) for k in _MODEL_FIELDS]
    for v in task:
        leaves.extend(v if isinstance(v, tuple) else (v,))
    static = tuple(getattr(p.task, k) for k in STATIC_TASK_FIELDS)
    return tuple(leaves), (static, widths)


def _unflatten(aux: tuple, leaves: Any) -> EnvParams:
    static, widths = aux
    leaves = list(leaves)
    n = len(_MODEL_FIELDS)
    model = _unchecked(CSTRParams, dict(zip(_MODEL_FIELDS, leaves[:n], strict=True)))
    task = dict(zip(STATIC_TASK_FIELDS, static, strict=True))
    i = n
    for name, w in zip(TRACED_TASK_FIELDS, widths, strict=True):
        task[name] = leaves[i] if w is None else tuple(leaves[i:i + w])
        i += 1 if w is None else w
    return _unchecked(EnvParams, {"model": model, "task": _unchecked(TaskConfig, task)})


jax.tree_util.register_pytree_node(EnvParams, _flatten, _unflatten)


def stack(params: list[EnvParams]) -> EnvParams:
    """Several reactors' parameters stacked on a leading axis (``vmap`` over it); they must share
    the static fields (:data:`STATIC_TASK_FIELDS`)."""
    if not params:
        raise ValueError("stack: give at least one EnvParams")
    ref = jax.tree_util.tree_structure(params[0])
    for i, p in enumerate(params[1:], 1):
        if jax.tree_util.tree_structure(p) != ref:
            diff = [k for k in STATIC_TASK_FIELDS if getattr(p.task, k) != getattr(params[0].task, k)]
            raise ValueError(f"stack: params[{i}] differs from params[0] in static field(s) {diff}")
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(xs), *params)  # ints stay int32 (windows)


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
        return episode.observe_f32(state, jax.random.normal(key, (2,), dtype=state.T.dtype), params.task, jnp)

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
        noise = jax.random.normal(key, (2,), dtype=state.T.dtype)  # the state reached keeps the dtype
        _, out = episode.step(episode.Episode(state, None, True), a, noise, make_integrator(params), params.model,
                              params.task, jnp, episode.observe_f32, freeze=False)
        nxt = out.state
        info = dict(out.info, state=jnp.stack([nxt.ca, nxt.T]), disturbance_step=nxt.disturbance_step)
        return out.obs, nxt, out.reward, out.cost, out.terminated, out.truncated, info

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
