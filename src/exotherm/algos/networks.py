"""Actor and critics as plain pytrees: OmniSafe's GaussianLearningActor and VCritic.

* MLP ``obs -> hidden... -> out`` with the hidden activation (tanh in Table 3) and an
  identity output layer (``omnisafe.utils.model.build_mlp_network``).
* Weights initialised as OmniSafe's ``initialize_layer`` (default ``kaiming_uniform`` with
  a = sqrt(5), i.e. U(-1/sqrt(fan_in), 1/sqrt(fan_in))), biases as torch's ``nn.Linear``
  default, U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
* The actor is a diagonal Gaussian with a state-independent, learnable ``log_std``
  initialised to 0 (std 1).  Actions are sampled unbounded; the environment clips.

Layers are stored as ``{"w": (in, out), "b": (out,)}`` so that ``x @ w + b``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

Array = Any
MLP = list  # list of {"w", "b"} layers

ACTIVATIONS = {
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "sigmoid": jax.nn.sigmoid,
    "softplus": jax.nn.softplus,
    "identity": lambda x: x,
}
INIT_MODES = ("kaiming_uniform", "xavier_normal", "glorot", "xavier_uniform", "orthogonal")
LOG_2PI = math.log(2.0 * math.pi)


class ActorCriticParams(NamedTuple):
    """OmniSafe's ConstraintActorCritic: actor, reward critic, cost critic."""

    actor: dict  # {"mean": MLP, "log_std": (act_dim,)}
    reward_critic: MLP
    cost_critic: MLP


def _init_weight(key: Array, fan_in: int, fan_out: int, mode: str) -> Array:
    shape = (fan_in, fan_out)
    if mode == "kaiming_uniform":
        bound = 1.0 / math.sqrt(fan_in)  # gain sqrt(2 / (1 + 5)) * sqrt(3 / fan_in)
        return jax.random.uniform(key, shape, jnp.float32, -bound, bound)
    if mode == "xavier_normal":
        std = math.sqrt(2.0 / (fan_in + fan_out))
        return std * jax.random.normal(key, shape, jnp.float32)
    if mode in ("glorot", "xavier_uniform"):
        bound = math.sqrt(6.0 / (fan_in + fan_out))
        return jax.random.uniform(key, shape, jnp.float32, -bound, bound)
    if mode == "orthogonal":
        return jax.nn.initializers.orthogonal(scale=math.sqrt(2.0))(key, shape, jnp.float32)
    raise ValueError(f"unknown weight_initialization_mode {mode!r}; known: {INIT_MODES}")


def init_mlp(key: Array, sizes: list[int] | tuple[int, ...], mode: str = "kaiming_uniform") -> MLP:
    """An MLP with layer sizes ``sizes`` (input first, output last)."""
    layers = []
    keys = jax.random.split(key, len(sizes) - 1)
    for k, fan_in, fan_out in zip(keys, sizes[:-1], sizes[1:], strict=True):
        kw, kb = jax.random.split(k)
        bound = 1.0 / math.sqrt(fan_in)
        layers.append({
            "w": _init_weight(kw, fan_in, fan_out, mode),
            "b": jax.random.uniform(kb, (fan_out,), jnp.float32, -bound, bound),
        })
    return layers


def mlp(layers: MLP, x: Array, activation: str = "tanh") -> Array:
    """Forward pass: activation on hidden layers, identity output."""
    act = ACTIVATIONS[activation]
    for layer in layers[:-1]:
        x = act(x @ layer["w"] + layer["b"])
    last = layers[-1]
    return x @ last["w"] + last["b"]


def init_actor_critic(key: Array, model_cfgs: Any, obs_dim: int, act_dim: int) -> ActorCriticParams:
    """Actor, reward critic and cost critic from ``cfg.model_cfgs``."""
    ka, kr, kc = jax.random.split(key, 3)
    mode = model_cfgs.weight_initialization_mode
    actor = {
        "mean": init_mlp(ka, [obs_dim, *model_cfgs.actor.hidden_sizes, act_dim], mode),
        "log_std": jnp.zeros((act_dim,), jnp.float32),
    }
    critic_sizes = [obs_dim, *model_cfgs.critic.hidden_sizes, 1]
    return ActorCriticParams(actor, init_mlp(kr, critic_sizes, mode), init_mlp(kc, critic_sizes, mode))


def actor_dist(actor: dict, obs: Array, activation: str = "tanh") -> tuple[Array, Array]:
    """Mean (..., act_dim) and std (act_dim,) of the Gaussian policy."""
    return mlp(actor["mean"], obs, activation), jnp.exp(actor["log_std"])


def value(critic: MLP, obs: Array, activation: str = "tanh") -> Array:
    """V(obs), shape obs.shape[:-1]."""
    return mlp(critic, obs, activation)[..., 0]


def gaussian_log_prob(mean: Array, std: Array, act: Array) -> Array:
    """log N(act; mean, std) summed over the action dimension."""
    z = (act - mean) / std
    return jnp.sum(-0.5 * z * z - jnp.log(std) - 0.5 * LOG_2PI, axis=-1)


def gaussian_entropy(std: Array) -> Array:
    """Per-dimension entropy of N(., std): 0.5 + 0.5 log(2 pi) + log std."""
    return 0.5 + 0.5 * LOG_2PI + jnp.log(std)


def gaussian_kl(mean_old: Array, std_old: Array, mean_new: Array, std_new: Array) -> Array:
    """KL(old || new) of diagonal Gaussians, summed over the action dimension."""
    var_ratio = (std_old / std_new) ** 2
    t = ((mean_old - mean_new) / std_new) ** 2
    return jnp.sum(0.5 * (var_ratio + t - 1.0 - jnp.log(var_ratio)), axis=-1)
