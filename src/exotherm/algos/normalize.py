"""OmniSafe's running normaliser (``omnisafe.common.normalizer.Normalizer``) as a pure function.

OmniSafe's wrappers call ``normalize(x)`` on every observation (reset, step and the
final observation of an ended episode), every reward and every cost during training:

1. push ``x`` into the running statistics (Chan-Golub-LeVeque parallel update),
   ``var = sumsq / (count - 1)`` (sample variance), ``std = max(sqrt(var), 1e-2)``;
2. while ``count <= 1`` return ``x`` unchanged (the very first sample is not normalised);
3. else return ``clip((x - mean) / std, -clip, clip)`` with the *updated* statistics.

The wrappers use ``clip=5`` for observations, rewards and costs.  Here one sample is
pushed at a time (one environment per seed, as the paper's OmniSafe runs).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

Array = Any
CLIP = 5.0
STD_FLOOR = 1e-2


class NormState(NamedTuple):
    mean: Array
    sumsq: Array
    std: Array
    count: Array  # int32 samples seen


def norm_init(shape: tuple[int, ...] = ()) -> NormState:
    z = jnp.zeros(shape, jnp.float32)
    return NormState(mean=z, sumsq=z, std=z, count=jnp.zeros((), jnp.int32))


def norm_push(state: NormState, x: Array) -> NormState:
    """Add one sample ``x`` (shape = the normaliser's shape)."""
    x = jnp.asarray(x, jnp.float32)
    n = state.count.astype(jnp.float32)
    count = state.count + 1
    c = count.astype(jnp.float32)
    first = state.count == 0
    delta = x - state.mean
    mean = jnp.where(first, x, state.mean + delta / c)
    # single-sample batch: sumsq_raw = 0, delta^2 * n * 1 / (n + 1)
    sumsq = jnp.where(first, jnp.zeros_like(x), state.sumsq + delta * delta * n / c)
    var = sumsq / jnp.maximum(c - 1.0, 1.0)
    std = jnp.where(count > 1, jnp.maximum(jnp.sqrt(var), STD_FLOOR), STD_FLOOR)
    # OmniSafe: var = sumsq / 0 -> nan after the first sample, std = max(nan, 1e-2); the
    # std is not used while count <= 1, so the floor stands in for it here.
    return NormState(mean=mean, sumsq=sumsq, std=std, count=count)


def norm_apply(state: NormState, x: Array, clip: float = CLIP) -> Array:
    """Normalise ``x`` with the current statistics (no update); identity while count <= 1."""
    y = jnp.clip((x - state.mean) / jnp.where(state.std > 0, state.std, 1.0), -clip, clip)
    return jnp.where(state.count <= 1, x, y)


def norm_push_apply(state: NormState, x: Array, clip: float = CLIP) -> tuple[NormState, Array]:
    """OmniSafe's ``Normalizer.normalize`` in training: push ``x``, then normalise it."""
    state = norm_push(state, x)
    return state, norm_apply(state, x, clip)


def norm_apply_np(mean: np.ndarray, std: np.ndarray, count: int, x: np.ndarray,
                  clip: float = CLIP) -> np.ndarray:
    """NumPy version of :func:`norm_apply` (used by loaded policies)."""
    x = np.asarray(x, dtype=np.float32)
    if count <= 1:
        return x
    return np.clip((x - mean) / std, -clip, clip).astype(np.float32)
