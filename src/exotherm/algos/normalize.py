"""OmniSafe's running normaliser (``omnisafe.common.normalizer.Normalizer``) as a pure function.

OmniSafe's wrappers call ``normalize(x)`` on every observation (reset, step and the
final observation of an ended episode), every reward and every cost during training:

1. push ``x`` into the running statistics (Chan-Golub-LeVeque parallel update),
   ``var = sumsq / (count - 1)`` (sample variance), ``std = max(sqrt(var), 1e-2)``;
2. while ``count <= 1`` return ``x`` unchanged (the very first sample is not normalised);
3. else return ``clip((x - mean) / std, -clip, clip)`` with the *updated* statistics.

The wrappers use ``clip=5`` for observations, rewards and costs.  Here one sample is
pushed at a time (one environment per seed, as the paper's OmniSafe runs).

A second rule for rewards and costs (``algo_cfgs.reward_normalize_mode`` /
``cost_normalize_mode`` = ``"scale"``) is Stable-Baselines3's ``VecNormalize``
(``stable_baselines3/common/vec_env/vec_normalize.py`` and ``running_mean_std.py``,
SB3 2.x), :func:`scale_push_apply`:

1. ``ret <- gamma * ret + x``: the discounted return of the episode so far;
2. push ``ret`` into a ``RunningMeanStd`` (mean 0, var 1, count 1e-4 at the start;
   population variance, parallel update);
3. return ``clip(x / sqrt(var + 1e-8), -10, 10)``: scaled by the std of the discounted
   *return*, not centred (a negative reward stays negative);
4. ``ret <- 0`` where the episode ended (terminated or truncated), and at every reset.

OmniSafe's rule (the default, ``"omnisafe"``) centres: with early runaway penalties the
running mean sits far below zero and an ordinary step earns a positive normalised reward.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

Array = Any
CLIP = 5.0
STD_FLOOR = 1e-2

#: The reward/cost normalisation rules (``algo_cfgs.reward_normalize_mode`` / ``cost_normalize_mode``).
MODES = ("omnisafe", "scale")
#: SB3 VecNormalize's defaults: ``clip_reward``, ``epsilon`` and RunningMeanStd's initial count.
SCALE_CLIP = 10.0
SCALE_EPS = 1e-8
RMS_EPSILON = 1e-4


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


def norm_push_batch(state: NormState, x: Array, weight: Array) -> NormState:
    """Add the rows of ``x`` (n, *shape) whose ``weight`` (n,) is true, at once (Chan-Golub-LeVeque
    parallel update): the statistics :func:`norm_push` reaches pushing them one by one, to rounding."""
    x = jnp.asarray(x, jnp.float32)
    w = jnp.asarray(weight, jnp.float32).reshape((-1,) + (1,) * (x.ndim - 1))
    nb = jnp.sum(w)
    mb = jnp.sum(w * x, axis=0) / jnp.maximum(nb, 1.0)
    m2b = jnp.sum(w * (x - mb) ** 2, axis=0)
    na = state.count.astype(jnp.float32)
    n = na + nb
    delta = mb - state.mean
    mean = jnp.where(n > 0, state.mean + delta * nb / jnp.maximum(n, 1.0), state.mean)
    sumsq = state.sumsq + m2b + delta * delta * na * nb / jnp.maximum(n, 1.0)
    count = state.count + nb.astype(jnp.int32)
    var = sumsq / jnp.maximum(n - 1.0, 1.0)
    std = jnp.where(count > 1, jnp.maximum(jnp.sqrt(var), STD_FLOOR), STD_FLOOR)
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


# ----------------------------------------------------------------------------- SB3's scale-only rule


class ReturnNormState(NamedTuple):
    """SB3 ``VecNormalize``'s reward statistics for one environment."""

    ret: Array  # () discounted return of the current episode (SB3's ``returns``)
    mean: Array  # () running mean of ret (``ret_rms.mean``; not used to normalise)
    var: Array  # () running population variance of ret (``ret_rms.var``)
    count: Array  # () int32 returns pushed; RunningMeanStd's count is count + 1e-4


def scale_init() -> ReturnNormState:
    """``RunningMeanStd(shape=())``: mean 0, var 1, count 1e-4; return 0."""
    f32 = jnp.float32
    return ReturnNormState(ret=jnp.zeros((), f32), mean=jnp.zeros((), f32), var=jnp.ones((), f32),
                           count=jnp.zeros((), jnp.int32))


def scale_reset(state: ReturnNormState) -> ReturnNormState:
    """``VecNormalize.reset``: the return restarts at 0, the statistics stay."""
    return state._replace(ret=jnp.zeros_like(state.ret))


def scale_push_apply(state: ReturnNormState, x: Array, done: Array, gamma: float,
                     clip: float = SCALE_CLIP) -> tuple[ReturnNormState, Array]:
    """``VecNormalize.step_wait`` for one reward ``x``: update the return statistics, then scale ``x``.

    ``ret = gamma ret + x``; RunningMeanStd with one sample (batch var 0):
    ``tot = n + 1``, ``mean += (ret - mean) / tot``, ``var = n / tot * (var + (ret - mean)^2 / tot)``
    (= SB3's ``(var n + delta^2 n / tot) / tot``), n the previous count incl. the 1e-4;
    output ``clip(x / sqrt(var + 1e-8), -clip, clip)``; then ``ret = 0`` where ``done``.
    """
    x = jnp.asarray(x, jnp.float32)
    ret = state.ret * jnp.float32(gamma) + x
    n = state.count.astype(jnp.float32) + jnp.float32(RMS_EPSILON)
    tot = n + 1.0
    delta = ret - state.mean
    mean = state.mean + delta / tot
    var = n / tot * (state.var + delta * delta / tot)
    y = jnp.clip(x / jnp.sqrt(var + SCALE_EPS), -clip, clip)
    ret = jnp.where(done, jnp.zeros_like(ret), ret)
    return ReturnNormState(ret=ret, mean=mean, var=var, count=state.count + 1), y


def scalar_norm_init(mode: str) -> NormState | ReturnNormState:
    """The reward or cost normaliser's initial state under ``mode`` (one of :data:`MODES`)."""
    if mode == "omnisafe":
        return norm_init(())
    if mode == "scale":
        return scale_init()
    raise ValueError(f"normalize mode must be one of {list(MODES)}, got {mode!r}")


def scalar_push_apply(mode: str, state: Any, x: Array, done: Array, gamma: float) -> tuple[Any, Array]:
    """One reward or cost through the normaliser of ``mode`` (training: statistics updated)."""
    if mode == "scale":
        return scale_push_apply(state, x, done, gamma)
    return norm_push_apply(state, x)
