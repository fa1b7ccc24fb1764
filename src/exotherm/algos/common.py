"""Shared pieces of every update: state types, optimisers, losses and OmniSafe's update loop.

See :mod:`exotherm.algos.registry` for the interface.  Everything here follows
``omnisafe/algorithms/on_policy/base/policy_gradient.py`` (0.5.0):

* separate Adam optimisers (torch defaults: betas (0.9, 0.999), eps 1e-8) for actor,
  reward critic and cost critic; the actor's lr decays linearly to 0 over the epochs
  (``LinearLR(start_factor=1, end_factor=0, total_iters=epochs)``), the critics' lr is
  constant (OmniSafe steps only the actor scheduler);
* gradients clipped as torch's ``clip_grad_norm_`` (per network, factor
  ``max_norm / (norm + 1e-6)`` capped at 1) when ``use_max_grad_norm``;
* critic loss ``mse(V, target) + critic_norm_coef * sum(p**2)`` when ``use_critic_norm``;
* ``update_iters`` passes over a fresh shuffle of the batch in minibatches of
  ``batch_size`` with the last partial minibatch kept (torch ``DataLoader(shuffle=True)``);
  per minibatch the reward critic, the cost critic (``use_cost``) and the actor take
  one step each; after each pass the mean KL(old || new) over the whole batch is
  computed and the loop stops early when ``kl_early_stop`` and KL > ``target_kl``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from exotherm.algos import networks as nets

Array = Any


class OptStates(NamedTuple):
    actor: Any
    reward_critic: Any
    cost_critic: Any


class AlgoState(NamedTuple):
    params: nets.ActorCriticParams
    opt: OptStates
    extra: Any = ()


class Batch(NamedTuple):
    """One epoch of one seed, as OmniSafe's ``buffer.get()`` plus logger statistics."""

    obs: Array  # (S, obs_dim) normalised
    act: Array  # (S, act_dim)
    logp: Array  # (S,)
    adv_r: Array  # (S,) standardised if standardized_rew_adv
    adv_c: Array  # (S,) centred if standardized_cost_adv
    target_v_r: Array  # (S,)
    target_v_c: Array  # (S,)
    discounted_ret: Array  # (S,)
    ep_ret: Array  # () windowed mean EpRet (NaN if no episode finished yet)
    ep_cost: Array  # () windowed mean EpCost = OmniSafe's Jc
    ep_len: Array  # ()
    epoch: Array  # () int32, 0-based


class Minibatch(NamedTuple):
    obs: Array
    act: Array
    logp: Array
    adv_r: Array
    adv_c: Array
    target_v_r: Array
    target_v_c: Array
    weight: Array  # 1 for real rows, 0 for padding of the last partial minibatch


ADAM = optax.scale_by_adam(b1=0.9, b2=0.999, eps=1e-8)


def num_epochs(cfg: Any) -> int:
    """OmniSafe: ``epochs = total_steps // steps_per_epoch``."""
    return int(cfg.train_cfgs.total_steps) // int(cfg.algo_cfgs.steps_per_epoch)


def actor_lr(cfg: Any, epoch: Array) -> Array:
    """The actor's learning rate during epoch ``epoch`` (0-based)."""
    if cfg.model_cfgs.actor.lr is None:  # OmniSafe: no actor optimiser
        return jnp.float32(0.0)
    lr = jnp.float32(cfg.model_cfgs.actor.lr)
    if cfg.model_cfgs.linear_lr_decay:
        e = jnp.asarray(epoch, jnp.float32)
        lr = lr * jnp.maximum(1.0 - e / num_epochs(cfg), 0.0)
    return lr


def logged_lr(cfg: Any, epoch: Array) -> Array:
    """``Train/LR`` as OmniSafe logs it: after the scheduler step of epoch ``epoch``."""
    return actor_lr(cfg, jnp.asarray(epoch) + 1)


def init_state(key: Array, cfg: Any, obs_dim: int, act_dim: int, extra: Any = ()) -> AlgoState:
    """Networks and fresh optimiser states."""
    params = nets.init_actor_critic(key, cfg.model_cfgs, obs_dim, act_dim)
    opt = OptStates(ADAM.init(params.actor), ADAM.init(params.reward_critic), ADAM.init(params.cost_critic))
    return AlgoState(params=params, opt=opt, extra=extra)


def wmean(x: Array, w: Array) -> Array:
    """Weighted mean over the leading axis (padding rows have weight 0)."""
    w = w.reshape(w.shape + (1,) * (x.ndim - w.ndim))
    return jnp.sum(x * w, axis=0) / jnp.sum(w)


def clip_grad_norm(grads: Any, max_norm: float) -> Any:
    """torch.nn.utils.clip_grad_norm_: scale by min(1, max_norm / (norm + 1e-6))."""
    norm = optax.tree.norm(grads)
    coef = jnp.minimum(max_norm / (norm + 1e-6), 1.0)
    return jax.tree_util.tree_map(lambda g: g * coef, grads)


def apply_grads(params: Any, opt_state: Any, grads: Any, lr: Array, cfg: Any) -> tuple[Any, Any]:
    """One torch-Adam step (with OmniSafe's gradient clipping) on one network."""
    if cfg.algo_cfgs.use_max_grad_norm:
        grads = clip_grad_norm(grads, cfg.algo_cfgs.max_grad_norm)
    updates, opt_state = ADAM.update(grads, opt_state, params)
    params = jax.tree_util.tree_map(lambda p, u: p - lr * u, params, updates)
    return params, opt_state


def _critic_loss(critic: Any, obs: Array, target: Array, weight: Array, cfg: Any) -> Array:
    v = nets.value(critic, obs, cfg.model_cfgs.critic.activation)
    loss = wmean((v - target) ** 2, weight)
    if cfg.algo_cfgs.use_critic_norm:
        sq = sum(jnp.sum(p * p) for p in jax.tree_util.tree_leaves(critic))
        loss = loss + cfg.algo_cfgs.critic_norm_coef * sq
    return loss


def reward_critic_loss(critic: Any, mb: Minibatch, cfg: Any) -> Array:
    return _critic_loss(critic, mb.obs, mb.target_v_r, mb.weight, cfg)


def cost_critic_loss(critic: Any, mb: Minibatch, cfg: Any) -> Array:
    return _critic_loss(critic, mb.obs, mb.target_v_c, mb.weight, cfg)


def log_prob(actor: Any, obs: Array, act: Array, cfg: Any) -> tuple[Array, Array, Array]:
    """(logp, mean, std) of ``act`` under the actor."""
    mean, std = nets.actor_dist(actor, obs, cfg.model_cfgs.actor.activation)
    return nets.gaussian_log_prob(mean, std, act), mean, std


def clip_surrogate_from_dist(mean: Array, std: Array, mb: Minibatch, adv: Array, cfg: Any) -> tuple[Array, dict]:
    """PPO's clipped surrogate (omnisafe ``PPO._loss_pi``) minus entropy_coef * entropy,
    from the actor's Gaussian (mean (B, act_dim), std (act_dim,)) on ``mb.obs``."""
    logp = nets.gaussian_log_prob(mean, std, mb.act)
    ratio = jnp.exp(logp - mb.logp)
    clip = cfg.algo_cfgs.clip
    ratio_c = jnp.clip(ratio, 1.0 - clip, 1.0 + clip)
    loss = -wmean(jnp.minimum(ratio * adv, ratio_c * adv), mb.weight)
    entropy = jnp.mean(nets.gaussian_entropy(std))  # state-independent std
    loss = loss - cfg.algo_cfgs.entropy_coef * entropy
    return loss, {"entropy": entropy, "ratio": wmean(ratio, mb.weight)}


def clip_surrogate_loss(actor: Any, mb: Minibatch, adv: Array, cfg: Any) -> tuple[Array, dict]:
    """:func:`clip_surrogate_from_dist` of the actor's parameters."""
    mean, std = nets.actor_dist(actor, mb.obs, cfg.model_cfgs.actor.activation)
    return clip_surrogate_from_dist(mean, std, mb, adv, cfg)


def _minibatches(key: Array, batch: Batch, batch_size: int) -> Minibatch:
    """One pass: a shuffle of the batch cut into ceil(n / batch_size) minibatches (leading axis).

    As torch's ``DataLoader(shuffle=True)``: the last minibatch holds the n mod batch_size
    remaining rows; it is padded with zero-weight rows to the static shape.
    """
    n = batch.obs.shape[0]
    nb = math.ceil(n / batch_size)
    perm = jax.random.permutation(key, n)
    pad = nb * batch_size - n
    idx = jnp.concatenate([perm, jnp.zeros((pad,), perm.dtype)])
    w = jnp.concatenate([jnp.ones((n,), jnp.float32), jnp.zeros((pad,), jnp.float32)])

    def take(x):
        return x[idx].reshape((nb, batch_size) + x.shape[1:])

    return Minibatch(take(batch.obs), take(batch.act), take(batch.logp), take(batch.adv_r), take(batch.adv_c),
                     take(batch.target_v_r), take(batch.target_v_c), w.reshape(nb, batch_size))


def mean_kl(actor_old_mean: Array, std_old: Array, actor: Any, obs: Array, cfg: Any) -> Array:
    """Mean over the batch of KL(old || new) summed over action dims."""
    mean, std = nets.actor_dist(actor, obs, cfg.model_cfgs.actor.activation)
    return jnp.mean(nets.gaussian_kl(actor_old_mean, std_old, mean, std))


ActorLoss = Callable[[Any, Minibatch, Any], tuple[Array, dict]]


class DistLoss:
    """An actor loss that depends on the actor only through its Gaussian on ``mb.obs``.

    ``DistLoss(fn)`` with ``fn(mean, std, mb, ctx) -> (loss, {"entropy", "ratio"})`` can be
    given to :func:`minibatch_update` instead of an :data:`ActorLoss`: the update is the
    same, but when actor and critics share the architecture they run as one stacked network
    (one batched matmul per layer, one Adam step over stacked moments), which is faster.
    ``DistLoss(fn)(actor, mb, ctx, activation)`` evaluates it from actor parameters.
    """

    def __init__(self, fn: Callable[[Array, Array, Minibatch, Any], tuple[Array, dict]]):
        self.fn = fn

    def __call__(self, actor: Any, mb: Minibatch, ctx: Any, activation: str = "tanh"):
        mean, std = nets.actor_dist(actor, mb.obs, activation)
        return self.fn(mean, std, mb, ctx)


def minibatch_update(key: Array, state: AlgoState, batch: Batch, cfg: Any, actor_loss: ActorLoss | DistLoss,
                     ctx: Any = None, update_critics: bool = True) -> tuple[AlgoState, dict]:
    """OmniSafe's ``PolicyGradient._update`` (see the module docstring), network by network.

    ``actor_loss(actor_params, mb, ctx) -> (loss, {"entropy": ..., "ratio": ...})``, or a
    :class:`DistLoss`.  This is the readable reference; the algorithms call
    :func:`exotherm.algos.fused_update.minibatch_update`, the same update with actor and critics
    stacked into one network where they can be (tested equal to this one).
    Returns the new state and the metrics of :func:`update_passes`.
    """
    lr_actor = actor_lr(cfg, batch.epoch)
    lr_critic = jnp.float32(cfg.model_cfgs.critic.lr)
    use_cost = bool(cfg.algo_cfgs.use_cost)
    activation = cfg.model_cfgs.actor.activation
    if isinstance(actor_loss, DistLoss):
        dist_loss = actor_loss

        def actor_loss(actor, mb, c):
            return dist_loss(actor, mb, c, activation)

    def mb_step(st: AlgoState, mb: Minibatch):
        p, o = st.params, st.opt
        rc, rc_opt = p.reward_critic, o.reward_critic
        cc, cc_opt = p.cost_critic, o.cost_critic
        loss_r = loss_c = jnp.float32(0.0)
        if update_critics:
            loss_r, g = jax.value_and_grad(reward_critic_loss)(rc, mb, cfg)
            rc, rc_opt = apply_grads(rc, rc_opt, g, lr_critic, cfg)
            if use_cost:
                loss_c, g = jax.value_and_grad(cost_critic_loss)(cc, mb, cfg)
                cc, cc_opt = apply_grads(cc, cc_opt, g, lr_critic, cfg)
        (loss_pi, aux), g = jax.value_and_grad(actor_loss, has_aux=True)(p.actor, mb, ctx)
        actor, actor_opt = apply_grads(p.actor, o.actor, g, lr_actor, cfg)
        st = st._replace(params=nets.ActorCriticParams(actor, rc, cc),
                         opt=OptStates(actor_opt, rc_opt, cc_opt))
        ratio = aux["ratio"]
        std = jnp.mean(jnp.exp(p.actor["log_std"]))  # OmniSafe logs actor.std in _loss_pi
        stats = jnp.stack([loss_pi, loss_r, loss_c, aux["entropy"], ratio, ratio * ratio, std])
        return st, (stats, ratio, wmean(mb.adv_r, mb.weight))

    return update_passes(key, state, batch, cfg, mb_step, state, lambda st: st.params.actor)


def update_passes(key: Array, state: AlgoState, batch: Batch, cfg: Any, step: Callable, rep: Any,
                  actor_of: Callable[[Any], Any]) -> tuple[Any, dict]:
    """The passes of :func:`minibatch_update` around a minibatch ``step``, and their metrics.

    ``step(rep, mb) -> (rep, (stats, ratio, adv))`` is one minibatch step on ``rep``, a
    representation of the networks and optimiser states (``state`` itself, or a stacked form);
    ``stats`` stacks (Loss_pi, Loss_reward_critic, Loss_cost_critic, entropy, ratio, ratio**2,
    std); ``actor_of(rep)`` gives the actor's parameters (for the per-pass KL).  ``state`` is
    the state before the update.  Returns the final ``rep`` and the metrics ``Loss/Loss_pi``,
    ``Loss/Loss_reward_critic``, ``Loss/Loss_cost_critic`` (if ``use_cost``), ``Train/Entropy``,
    ``Train/PolicyRatio`` (+ ``/Min``, ``/Max``, ``/Std`` over minibatches), ``Train/KL``,
    ``Train/StopIter``, ``Train/PolicyStd`` (mean over minibatches of the std before each step,
    as OmniSafe's ``_loss_pi`` logs it), ``Value/Adv`` (mean adv_r of the last minibatch, as
    OmniSafe logs it).
    """
    a = cfg.algo_cfgs
    n = batch.obs.shape[0]
    nb = math.ceil(n / a.batch_size)
    use_cost = bool(a.use_cost)
    old_mean, old_std = nets.actor_dist(state.params.actor, batch.obs, cfg.model_cfgs.actor.activation)
    old_mean = jax.lax.stop_gradient(old_mean)

    def one_pass(carry):
        i, _, rep, acc, rmin, rmax, _, _ = carry
        mbs = _minibatches(jax.random.fold_in(key, i), batch, a.batch_size)
        rep, (stats, ratios, advs) = jax.lax.scan(step, rep, mbs)
        kl = mean_kl(old_mean, old_std, actor_of(rep), batch.obs, cfg)
        stop = jnp.asarray(bool(a.kl_early_stop)) & (kl > a.target_kl)
        return (i + 1, stop, rep, acc + stats.sum(0), jnp.minimum(rmin, ratios.min()),
                jnp.maximum(rmax, ratios.max()), kl, advs[-1])

    def cond(carry):
        i, stop = carry[0], carry[1]
        return (i < a.update_iters) & ~stop

    f32 = jnp.float32
    init = (jnp.int32(0), jnp.asarray(False), rep, jnp.zeros((7,), f32), f32(jnp.inf), f32(-jnp.inf),
            f32(0.0), f32(0.0))
    iters, _, rep, acc, rmin, rmax, kl, adv_last = jax.lax.while_loop(cond, one_pass, init)
    m = acc / (iters * nb).astype(f32)
    metrics = {
        "Loss/Loss_pi": m[0],
        "Loss/Loss_reward_critic": m[1],
    }
    if use_cost:
        metrics["Loss/Loss_cost_critic"] = m[2]
    metrics.update({
        "Train/Entropy": m[3],
        "Train/PolicyRatio": m[4],
        "Train/PolicyRatio/Min": rmin,
        "Train/PolicyRatio/Max": rmax,
        "Train/PolicyRatio/Std": jnp.sqrt(jnp.maximum(m[5] - m[4] ** 2, 0.0)),
        "Train/KL": kl,
        "Train/StopIter": iters.astype(f32),
        "Train/PolicyStd": m[6],
        "Value/Adv": adv_last,
    })
    return rep, metrics


def critic_update(key: Array, state: AlgoState, batch: Batch, cfg: Any) -> tuple[AlgoState, dict]:
    """The critics-only loop of OmniSafe's ``NaturalPG._update`` (all ``update_iters`` passes)."""
    a = cfg.algo_cfgs
    n = batch.obs.shape[0]
    nb = math.ceil(n / a.batch_size)
    lr_critic = jnp.float32(cfg.model_cfgs.critic.lr)
    use_cost = bool(a.use_cost)

    def mb_step(st: AlgoState, mb: Minibatch):
        p, o = st.params, st.opt
        loss_r, g = jax.value_and_grad(reward_critic_loss)(p.reward_critic, mb, cfg)
        rc, rc_opt = apply_grads(p.reward_critic, o.reward_critic, g, lr_critic, cfg)
        cc, cc_opt, loss_c = p.cost_critic, o.cost_critic, jnp.float32(0.0)
        if use_cost:
            loss_c, g = jax.value_and_grad(cost_critic_loss)(cc, mb, cfg)
            cc, cc_opt = apply_grads(cc, cc_opt, g, lr_critic, cfg)
        st = st._replace(params=p._replace(reward_critic=rc, cost_critic=cc),
                         opt=o._replace(reward_critic=rc_opt, cost_critic=cc_opt))
        return st, jnp.stack([loss_r, loss_c])

    def one_pass(st, i):
        st, losses = jax.lax.scan(mb_step, st, _minibatches(jax.random.fold_in(key, i), batch, a.batch_size))
        return st, losses.sum(0)

    state, losses = jax.lax.scan(one_pass, state, jnp.arange(a.update_iters))
    m = losses.sum(0) / (a.update_iters * nb)
    metrics = {"Loss/Loss_reward_critic": m[0]}
    if use_cost:
        metrics["Loss/Loss_cost_critic"] = m[1]
    return state, metrics


def single_value_stats(key: str, value: Array) -> dict:
    """OmniSafe's ``min_and_max`` columns of a key stored once per epoch."""
    v = jnp.asarray(value, jnp.float32)
    return {key: v, f"{key}/Min": v, f"{key}/Max": v, f"{key}/Std": jnp.zeros_like(v)}
