"""The fused minibatch update: :func:`exotherm.algos.common.minibatch_update` with actor and critics stacked.

When the actor loss depends on the actor only through its Gaussian on the minibatch
(:class:`~exotherm.algos.common.DistLoss`), the action is 1-D and actor and critics have
the same architecture, the actor's mean network, the reward critic and the cost critic are
stacked on a leading axis K and run as one network: one batched matmul per layer, one
gradient of the summed losses (the networks are independent, so each gets its own), torch's
``clip_grad_norm_`` per network and one Adam step over the stacked moments, written out here
(:func:`_adam_direction`, optax ``scale_by_adam``'s arithmetic with a step count per network).
The update is the same as the generic one (``tests/test_engine.py`` and
``tests/test_algos_math.py`` hold them equal); it is kept because it is faster, as
``benchmarks/train_throughput.py`` measures (docs/algorithms.md, "Performance").
The passes, the KL early stop and the metrics are :func:`exotherm.algos.common.update_passes`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from exotherm.algos import common
from exotherm.algos import networks as nets

Array = Any


def _stack(trees: list) -> Any:
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def _unstack(tree: Any, k: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[k], tree)


def _per_net_sumsq(tree: Any) -> Array:
    """(K,) sums of squares of a stacked tree, one per network."""
    return sum(jnp.sum(x * x, axis=tuple(range(1, x.ndim))) for x in jax.tree_util.tree_leaves(tree))


def _stacked_mlp(W: list, obs: Array, activation: str) -> Array:
    """K same-shaped MLPs on the same inputs: (B, d) -> (K, B, out)."""
    act = nets.ACTIVATIONS[activation]
    h = jnp.einsum("bi,kio->kbo", obs, W[0]["w"]) + W[0]["b"][:, None, :]
    for layer in W[1:]:
        h = jnp.einsum("kbi,kio->kbo", act(h), layer["w"]) + layer["b"][:, None, :]
    return h


class _Fused(NamedTuple):
    """Actor mean net, reward critic (and cost critic) stacked on a leading axis K."""

    W: Any  # stacked MLP layers
    log_std: Array
    mu: Any  # Adam first moments of W
    nu: Any  # Adam second moments of W
    mu_ls: Array
    nu_ls: Array
    count: Array  # (K,) int32 Adam steps of each network


def can_fuse(actor_loss: Any, cfg: Any, update_critics: bool, act_dim: int) -> bool:
    """Whether the stacked form applies: a DistLoss, critics updated, one action, equal architectures."""
    m = cfg.model_cfgs
    return (isinstance(actor_loss, common.DistLoss) and update_critics and act_dim == 1
            and tuple(m.actor.hidden_sizes) == tuple(m.critic.hidden_sizes)
            and m.actor.activation == m.critic.activation)


def _to_fused(state: common.AlgoState, use_cost: bool) -> _Fused:
    p, o = state.params, state.opt
    nets_ = [p.actor["mean"], p.reward_critic] + ([p.cost_critic] if use_cost else [])
    opts = [o.actor, o.reward_critic] + ([o.cost_critic] if use_cost else [])
    return _Fused(
        W=_stack(nets_), log_std=p.actor["log_std"],
        mu=_stack([opts[0].mu["mean"]] + [s.mu for s in opts[1:]]),
        nu=_stack([opts[0].nu["mean"]] + [s.nu for s in opts[1:]]),
        mu_ls=opts[0].mu["log_std"], nu_ls=opts[0].nu["log_std"],
        count=jnp.stack([s.count for s in opts]),
    )


def _from_fused(f: _Fused, state: common.AlgoState, use_cost: bool) -> common.AlgoState:
    p, o = state.params, state.opt
    actor = {"mean": _unstack(f.W, 0), "log_std": f.log_std}
    actor_opt = o.actor._replace(count=f.count[0], mu={"mean": _unstack(f.mu, 0), "log_std": f.mu_ls},
                                 nu={"mean": _unstack(f.nu, 0), "log_std": f.nu_ls})
    rc_opt = o.reward_critic._replace(count=f.count[1], mu=_unstack(f.mu, 1), nu=_unstack(f.nu, 1))
    cc, cc_opt = p.cost_critic, o.cost_critic
    if use_cost:
        cc = _unstack(f.W, 2)
        cc_opt = o.cost_critic._replace(count=f.count[2], mu=_unstack(f.mu, 2), nu=_unstack(f.nu, 2))
    return state._replace(params=nets.ActorCriticParams(actor, _unstack(f.W, 1), cc),
                          opt=common.OptStates(actor_opt, rc_opt, cc_opt))


_B1, _B2, _EPS = 0.9, 0.999, 1e-8


def _adam_direction(g: Array, mu: Array, nu: Array, count: Array) -> tuple[Array, Array, Array]:
    """optax ``scale_by_adam`` for one leaf whose leading axis is the network (count per network)."""
    mu = (1 - _B1) * g + _B1 * mu
    nu = (1 - _B2) * (g**2) + _B2 * nu
    shape = (-1,) + (1,) * (g.ndim - 1)
    bc1 = (1 - _B1**count).astype(g.dtype).reshape(shape)
    bc2 = (1 - _B2**count).astype(g.dtype).reshape(shape)
    return (mu / bc1) / (jnp.sqrt(nu / bc2) + _EPS), mu, nu


def minibatch_update(key: Array, state: common.AlgoState, batch: common.Batch, cfg: Any,
                     actor_loss: common.ActorLoss | common.DistLoss, ctx: Any = None,
                     update_critics: bool = True) -> tuple[common.AlgoState, dict]:
    """:func:`exotherm.algos.common.minibatch_update`, stacked where :func:`can_fuse` (else the generic one)."""
    if not can_fuse(actor_loss, cfg, update_critics, state.params.actor["log_std"].shape[0]):
        return common.minibatch_update(key, state, batch, cfg, actor_loss, ctx, update_critics)
    a = cfg.algo_cfgs
    lr_actor = common.actor_lr(cfg, batch.epoch)
    lr_critic = jnp.float32(cfg.model_cfgs.critic.lr)
    use_cost = bool(a.use_cost)
    activation = cfg.model_cfgs.actor.activation
    K = 3 if use_cost else 2
    lrs = jnp.stack([lr_actor, lr_critic, lr_critic][:K])
    coef = float(a.critic_norm_coef) if a.use_critic_norm else 0.0
    wmean = common.wmean

    def fused_loss(params, mb: common.Minibatch):
        W, log_std = params
        out = _stacked_mlp(W, mb.obs, activation)  # (K, B, 1)
        loss_pi, aux = actor_loss.fn(out[0], jnp.exp(log_std), mb, ctx)
        sq = _per_net_sumsq(W) if coef else jnp.zeros((K,), jnp.float32)
        loss_r = wmean((out[1, :, 0] - mb.target_v_r) ** 2, mb.weight) + coef * sq[1]
        loss_c = jnp.float32(0.0)
        if use_cost:
            loss_c = wmean((out[2, :, 0] - mb.target_v_c) ** 2, mb.weight) + coef * sq[2]
        return loss_pi + loss_r + loss_c, (loss_pi, loss_r, loss_c, aux)

    def fused_step(f: _Fused, mb: common.Minibatch):
        # the networks are independent: the gradient of the summed losses is each one's own
        (_, (loss_pi, loss_r, loss_c, aux)), (gW, gls) = jax.value_and_grad(fused_loss, has_aux=True)(
            (f.W, f.log_std), mb)
        if a.use_max_grad_norm:  # torch clip_grad_norm_ per network (the actor includes log_std)
            norm = jnp.sqrt(_per_net_sumsq(gW).at[0].add(jnp.sum(gls * gls)))
            c = jnp.minimum(a.max_grad_norm / (norm + 1e-6), 1.0)
            gW = jax.tree_util.tree_map(lambda g: g * c.reshape((-1,) + (1,) * (g.ndim - 1)), gW)
            gls = gls * c[0]
        count = f.count + 1
        moves = jax.tree_util.tree_map(lambda g, m, v: _adam_direction(g, m, v, count), gW, f.mu, f.nu)
        is_t = lambda x: isinstance(x, tuple)  # noqa: E731
        uW = jax.tree_util.tree_map(lambda t: t[0], moves, is_leaf=is_t)
        mu = jax.tree_util.tree_map(lambda t: t[1], moves, is_leaf=is_t)
        nu = jax.tree_util.tree_map(lambda t: t[2], moves, is_leaf=is_t)
        uls, mu_ls, nu_ls = _adam_direction(gls[None], f.mu_ls[None], f.nu_ls[None], count[:1])
        W = jax.tree_util.tree_map(lambda w, u: w - lrs.reshape((-1,) + (1,) * (w.ndim - 1)) * u, f.W, uW)
        std = jnp.mean(jnp.exp(f.log_std))  # before the step, as OmniSafe's _loss_pi logs it
        f = _Fused(W, f.log_std - lr_actor * uls[0], mu, nu, mu_ls[0], nu_ls[0], count)
        ratio = aux["ratio"]
        stats = jnp.stack([loss_pi, loss_r, loss_c, aux["entropy"], ratio, ratio * ratio, std])
        return f, (stats, ratio, wmean(mb.adv_r, mb.weight))

    def actor_of(f: _Fused) -> Any:
        return {"mean": _unstack(f.W, 0), "log_std": f.log_std}

    rep, metrics = common.update_passes(key, state, batch, cfg, fused_step, _to_fused(state, use_cost), actor_of)
    return _from_fused(rep, state, use_cost), metrics
