"""One epoch's rollout over the JAX environment, as OmniSafe's ``OnPolicyAdapter.rollout``.

OmniSafe 0.5.0 semantics reproduced (``omnisafe/adapter/onpolicy_adapter.py``,
``omnisafe/envs/wrapper.py``), for one environment per seed:

* every epoch starts with ``env.reset()``: the episode cut off at the end of the previous
  epoch is abandoned (not logged), and the episode counters restart at 0;
* the wrappers normalise (push, then normalise, clip 5) the reset observation, every
  next observation, the final observation of an ended episode (pushed before the reset
  observation of the next one), every reward and every cost; the agent and the critics
  only see normalised values; EpRet/EpCost/EpLen accumulate the *raw* reward and cost;
  with ``reward_normalize_mode`` / ``cost_normalize_mode`` = ``"scale"`` the reward / cost
  goes through SB3 VecNormalize's rule instead (scaled by the running std of the
  discounted return, clip 10, see :mod:`exotherm.algos.normalize`), whose return
  restarts at 0 at every reset, the epoch's first included;
* the action is a sample of the Gaussian policy, unclipped in the buffer (the environment
  clips it), with its log-probability;
* a path ends at termination (bootstrap 0), at truncation (bootstrap V(normalised final
  observation)) and at the epoch end (bootstrap V(normalised next observation));
* a finished episode (terminated or truncated) pushes (EpRet, EpCost, EpLen) into the
  windows of the last ``window_lens`` episodes, which persist across epochs.

An optional **action filter** (a shield, :class:`ActionFilter`; ``None`` = the program above,
unchanged) sits between the agent and the environment: it sees the raw (unnormalised)
measurement and the agent's sample a_RL and returns the action the environment steps.  The
buffer keeps a_RL and its log-probability (a post-posed shield, Alshiekh et al. 2018); the
agent learns from the filtered action's outcome, plus ``shield_cfgs.penalty`` charged as cost
in every step the filter changed the action.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from exotherm.algos import networks as nets
from exotherm.algos.normalize import NormState, ReturnNormState, norm_push_apply, scalar_push_apply, scale_reset

Array = Any


class EpWindow(NamedTuple):
    """Ring buffers of the last W finished episodes (OmniSafe's logger deques)."""

    ret: Array  # (W,)
    cost: Array  # (W,)
    length: Array  # (W,)
    count: Array  # () int32 episodes pushed so far


class Norms(NamedTuple):
    obs: NormState
    reward: NormState | ReturnNormState  # by algo_cfgs.reward_normalize_mode
    cost: NormState | ReturnNormState  # by algo_cfgs.cost_normalize_mode


class Trajectory(NamedTuple):
    obs: Array  # (S, obs_dim) normalised obs seen by the agent
    act: Array  # (S, act_dim)
    logp: Array  # (S,)
    reward: Array  # (S,) normalised if reward_normalize
    cost: Array  # (S,) normalised if cost_normalize
    terminated: Array  # (S,) bool
    truncated: Array  # (S,) bool
    final_obs: Array  # (S, obs_dim) normalised observation reached (meaningful where done)
    next_obs: Array  # (S, obs_dim) normalised next observation (after auto-reset)
    raw_reward: Array  # (S,)
    raw_cost: Array  # (S,) as charged: the env's cost plus the filter's intervention penalty
    delta: Array = None  # (S,) |a - a_RL| of the action filter (None without one)


class ActionFilter(Protocol):
    """An action transformation between the agent and the environment (pure JAX, one environment).

    ``data`` is its pytree of arrays (an argument of the jitted epoch); ``state`` its memory within
    an episode (``init(data)`` at every reset).
    """

    def init(self, data: Any) -> Any: ...

    def apply(self, data: Any, state: Any, obs: Array, act: Array) -> tuple[Array, Any, Array]:
        """(action to step (act_dim,), next state, |action - act| ()) for the raw measurement ``obs``."""
        ...


def window_init(size: int) -> EpWindow:
    z = jnp.zeros((size,), jnp.float32)
    return EpWindow(z, z, z, jnp.zeros((), jnp.int32))


def window_push(w: EpWindow, done: Array, ret: Array, cost: Array, length: Array) -> EpWindow:
    size = w.ret.shape[0]
    i = w.count % size

    def put(buf, v):
        return buf.at[i].set(jnp.where(done, v, buf[i]))

    return EpWindow(put(w.ret, ret), put(w.cost, cost), put(w.length, length),
                    w.count + done.astype(jnp.int32))


def window_means(w: EpWindow) -> tuple[Array, Array, Array]:
    """Mean EpRet, EpCost, EpLen over the window (NaN while empty)."""
    size = w.ret.shape[0]
    n = jnp.minimum(w.count, size)
    valid = (jnp.arange(size) < n).astype(jnp.float32)
    denom = jnp.where(n > 0, n.astype(jnp.float32), jnp.nan)
    return tuple(jnp.sum(b * valid) / denom for b in (w.ret, w.cost, w.length))


def _maybe_norm(flag: bool, state: NormState, x: Array) -> tuple[NormState, Array]:
    return norm_push_apply(state, x) if flag else (state, x)


def _maybe_norm_scalar(flag: bool, mode: str, state: Any, x: Array, done: Array,
                       gamma: float) -> tuple[Any, Array]:
    return scalar_push_apply(mode, state, x, done, gamma) if flag else (state, x)


def _reset_scalar(flag: bool, mode: str, state: Any) -> Any:
    return scale_reset(state) if flag and mode == "scale" else state


def _select(pred: Array, a: Any, b: Any) -> Any:
    return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def rollout(key: Array, actor: dict, norms: Norms, window: EpWindow, cfg: Any, env: Any,
            env_params: Any, action_filter: ActionFilter | None = None,
            filter_data: Any = None) -> tuple[Trajectory, Norms, EpWindow]:
    """``steps_per_epoch`` steps of one seed with ``lax.scan`` (``action_filter``: see the module doc)."""
    a = cfg.algo_cfgs
    act_dim = actor["log_std"].shape[0]
    activation = cfg.model_cfgs.actor.activation
    k_reset, k_steps = jax.random.split(key)
    raw0, env_state = env.reset(k_reset, env_params)
    obs_norm, obs0 = _maybe_norm(a.obs_normalize, norms.obs, raw0)
    zero = jnp.zeros((), jnp.float32)

    def step(carry, k):
        if action_filter is not None:
            carry, (raw, f_state) = carry
        env_state, obs, obs_norm, rew_norm, cost_norm, ep_ret, ep_cost, ep_len, window = carry
        k_act, k_env = jax.random.split(k)
        mean, std = nets.actor_dist(actor, obs, activation)
        act = mean + std * jax.random.normal(k_act, (act_dim,), jnp.float32)
        logp = nets.gaussian_log_prob(mean, std, act)
        applied = act
        if action_filter is not None:
            applied, f_state, delta = action_filter.apply(filter_data, f_state, raw, act)
        raw_next, env_state, r, c, term, trunc, info = env.step(k_env, env_state, applied, env_params)
        r = jnp.asarray(r, jnp.float32)
        c = jnp.asarray(c, jnp.float32)
        if action_filter is not None:
            c = c + jnp.float32(cfg.shield_cfgs.penalty) * (delta > 0).astype(jnp.float32)
        done = term | trunc
        if a.obs_normalize:
            pushed, final = norm_push_apply(obs_norm, info["final_obs"])
            obs_norm = _select(done, pushed, obs_norm)
            obs_norm, next_obs = norm_push_apply(obs_norm, raw_next)
        else:
            final, next_obs = info["final_obs"], raw_next
        # the discounted return of the "scale" rule uses algo_cfgs.gamma for the cost too, as the
        # cost GAE does
        rew_norm, r_n = _maybe_norm_scalar(a.reward_normalize, a.reward_normalize_mode, rew_norm, r, done,
                                           a.gamma)
        cost_norm, c_n = _maybe_norm_scalar(a.cost_normalize, a.cost_normalize_mode, cost_norm, c, done,
                                            a.gamma)
        ep_ret, ep_cost, ep_len = ep_ret + r, ep_cost + c, ep_len + 1.0
        window = window_push(window, done, ep_ret, ep_cost, ep_len)
        ep_ret, ep_cost, ep_len = (jnp.where(done, zero, x) for x in (ep_ret, ep_cost, ep_len))
        out = Trajectory(obs, act, logp, r_n, c_n, term, trunc, final.astype(jnp.float32),
                         next_obs.astype(jnp.float32), r, c)
        carry = (env_state, next_obs.astype(jnp.float32), obs_norm, rew_norm, cost_norm,
                 ep_ret, ep_cost, ep_len, window)
        if action_filter is not None:  # raw_next is the reset observation where the episode ended
            f_state = _select(done, action_filter.init(filter_data), f_state)
            out = out._replace(delta=delta)
            carry = (carry, (raw_next, f_state))
        return carry, out

    rew_norm0 = _reset_scalar(a.reward_normalize, a.reward_normalize_mode, norms.reward)
    cost_norm0 = _reset_scalar(a.cost_normalize, a.cost_normalize_mode, norms.cost)
    init = (env_state, obs0.astype(jnp.float32), obs_norm, rew_norm0, cost_norm0, zero, zero, zero, window)
    if action_filter is not None:
        init = (init, (raw0, action_filter.init(filter_data)))
    keys = jax.random.split(k_steps, a.steps_per_epoch)
    carry, traj = jax.lax.scan(step, init, keys)
    if action_filter is not None:
        carry = carry[0]
    _, _, obs_norm, rew_norm, cost_norm, _, _, _, window = carry
    return traj, Norms(obs_norm, rew_norm, cost_norm), window
