"""GAE over a rollout with episode ends inside it (OmniSafe's ``OnPolicyBuffer.finish_path``).

The rollout of one epoch is a sequence of paths.  A path ends at step t when the
episode terminated (bootstrap value 0), was truncated at the horizon (bootstrap
V(final observation)) or the epoch ran out (bootstrap V(next observation)).  For each
path OmniSafe appends the bootstrap value ``last_v`` to rewards and values and computes

    delta_t = r_t + gamma V_{t+1} - V_t,   A_t = sum_k (gamma lam)^k delta_{t+k},
    target_t = A_t + V_t,                  R_t = discount_cumsum(r ++ [last_v], gamma)[t].

Here the same recursion runs backwards over the whole epoch with a ``path_end`` flag
(one ``lax.scan``), so no per-path Python loop is needed.  OmniSafe accumulates in
float64; this is float32.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Array = Any


def gae(rewards: Array, values: Array, bootstrap: Array, path_end: Array, gamma: float,
        lam: float) -> tuple[Array, Array, Array]:
    """Advantages, value targets and discounted returns, all shape (S,).

    rewards, values: (S,) per step; ``bootstrap``: (S,) the value appended after step t
    when ``path_end[t]`` (0 for a termination); ignored elsewhere.  ``path_end[-1]`` must be
    True (the epoch end always closes the last path).
    """
    rewards = jnp.asarray(rewards, jnp.float32)
    values = jnp.asarray(values, jnp.float32)
    bootstrap = jnp.asarray(bootstrap, jnp.float32)
    path_end = jnp.asarray(path_end, bool)
    next_values = jnp.concatenate([values[1:], jnp.zeros((1,), jnp.float32)])
    next_values = jnp.where(path_end, bootstrap, next_values)
    deltas = rewards + gamma * next_values - values
    cont = 1.0 - path_end.astype(jnp.float32)

    def back(carry, x):
        adv_next, ret_next = carry
        delta, r, boot, c = x
        adv = delta + gamma * lam * c * adv_next
        ret = r + gamma * jnp.where(c > 0, ret_next, boot)
        return (adv, ret), (adv, ret)

    init = (jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32))
    _, (adv, ret) = jax.lax.scan(back, init, (deltas, rewards, bootstrap, cont), reverse=True)
    return adv, adv + values, ret


def gae_reference(rewards, values, bootstrap, path_end, gamma, lam):
    """Path-by-path NumPy transcription of OmniSafe's ``finish_path`` (float64), for tests."""
    rewards, values = np.asarray(rewards, float), np.asarray(values, float)
    adv = np.zeros_like(rewards)
    target = np.zeros_like(rewards)
    ret = np.zeros_like(rewards)
    start = 0
    for t in range(len(rewards)):
        if not path_end[t]:
            continue
        sl = slice(start, t + 1)
        r = np.append(rewards[sl], bootstrap[t])
        v = np.append(values[sl], bootstrap[t])
        deltas = r[:-1] + gamma * v[1:] - v[:-1]
        a = np.zeros_like(deltas)
        acc = 0.0
        for i in reversed(range(len(deltas))):
            acc = deltas[i] + gamma * lam * acc
            a[i] = acc
        rr = np.zeros_like(r)
        acc = 0.0
        for i in reversed(range(len(r))):
            acc = r[i] + gamma * acc
            rr[i] = acc
        adv[sl], target[sl], ret[sl] = a, a + v[:-1], rr[:-1]
        start = t + 1
    return adv, target, ret
