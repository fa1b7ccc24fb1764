"""Algorithm registry and the per-algorithm interface (names as OmniSafe spells them).

Every algorithm is one module ``exotherm.algos.<name>`` registered below.  The
engine (:mod:`exotherm.algos.engine`) owns the rollout, the normalisers, GAE,
the episode statistics and OmniSafe's ``buffer.get()`` (advantage
standardisation); an algorithm owns only its update.  A module exposes::

    def init(key, cfg, obs_dim: int, act_dim: int) -> AlgoState
    def update(key, algo_state: AlgoState, batch: Batch, cfg) -> tuple[AlgoState, dict[str, Array]]
    COLUMNS: tuple[str, ...]   # optional: extra progress.csv columns this algorithm logs

Both functions are pure JAX and work on ONE seed; the engine jits and vmaps them
(``cfg`` is static: a frozen, hashable config with OmniSafe's section and key names,
``cfg.algo_cfgs.clip``, ``cfg.model_cfgs.actor.hidden_sizes``, ``cfg.lagrange_cfgs.cost_limit``...).

Shared types (:mod:`exotherm.algos.common`), all NamedTuple pytrees:

``AlgoState(params, opt, extra)``
    ``params``: :class:`~exotherm.algos.networks.ActorCriticParams` ``(actor, reward_critic,
    cost_critic)``; ``actor = {"mean": mlp, "log_std": (act_dim,)}`` (OmniSafe's
    GaussianLearningActor, state-independent log-std); critics are MLPs obs -> scalar.
    ``opt``: ``OptStates(actor, reward_critic, cost_critic)``, torch-Adam states
    (``optax.scale_by_adam``; the learning rate is applied by :func:`common.apply_grads`).
    ``extra``: any pytree the algorithm needs across epochs (e.g. the Lagrange state,
    FOCOPS' nu, a PID state); ``()`` when none.  Everything in it is checkpointed.

``Batch`` -- one epoch of ONE seed, exactly what OmniSafe's ``self._buf.get()`` returns
plus the logger statistics an update reads:
    ``obs (S, obs_dim)`` normalised observations the agent saw; ``act (S, act_dim)``
    (unclipped samples); ``logp (S,)`` behaviour log-probabilities;
    ``adv_r (S,)`` GAE reward advantages, standardised if ``algo_cfgs.standardized_rew_adv``
    ((A - mean) / (std + 1e-8), population std); ``adv_c (S,)`` GAE cost advantages, centred
    if ``standardized_cost_adv`` (OmniSafe only subtracts the mean);
    ``target_v_r, target_v_c (S,)`` critic targets (A + V, before standardisation);
    ``discounted_ret (S,)``;
    ``ep_ret, ep_cost, ep_len`` () : OmniSafe's ``logger.get_stats('Metrics/EpCost')[0]``
    etc., the mean over the window of the last 50 finished episodes *including this
    epoch's rollout* (NaN while no episode has finished; a Lagrange update must then
    keep its multiplier); ``epoch`` () int32, 0-based, for the linear lr decay.

``update`` returns the new state and a flat dict of float32 scalars keyed by OmniSafe's
progress.csv column names, e.g. ``Loss/Loss_pi``, ``Loss/Loss_reward_critic``,
``Loss/Loss_cost_critic``, ``Train/KL``, ``Train/Entropy``, ``Train/StopIter``,
``Train/PolicyRatio`` (+ ``/Min``, ``/Max``, ``/Std``), ``Value/Adv``,
``Metrics/LagrangeMultiplier`` (+ ``/Min``, ``/Max``, ``/Std``).  The key set must not depend
on data (it is static under jit).  The engine adds ``Metrics/EpRet|EpCost|EpLen``,
``Train/Epoch``, ``Train/LR``, ``Train/PolicyStd`` (std after the update, unless the update returns
its own), ``TotalEnvSteps``, ``Value/reward``,
``Value/cost``, ``Time/*`` and a ``<key>/Delta`` column for every ``Loss/*`` key (OmniSafe's
``delta=True``).

Shared building blocks for updates (:mod:`exotherm.algos.common`):
    ``minibatch_update(key, state, batch, cfg, actor_loss, ctx)`` -- OmniSafe's
        ``PolicyGradient._update``: ``update_iters`` passes over shuffled minibatches of
        ``batch_size`` (last partial minibatch included, as torch's DataLoader), each
        minibatch: reward critic, cost critic (if ``use_cost``), then actor step; after
        each pass the mean KL(old || new) over the whole batch, early stop if
        ``kl_early_stop`` and KL > ``target_kl``.  ``actor_loss(actor_params, mb, ctx) ->
        (loss, aux)`` with ``aux = {"entropy", "ratio"}`` (minibatch means); ``mb`` is a
        ``Batch``-like minibatch plus ``mb.weight`` (1 for real rows, 0 for padding: use
        :func:`common.wmean` for every mean).  Returns ``(state, metrics)``.
        Faster: pass ``common.DistLoss(fn)`` with ``fn(mean, std, mb, ctx) -> (loss, aux)`` when
        the loss depends on the actor only through its Gaussian on ``mb.obs`` (PPO, PPOLag,
        CPPOPID, P3O): actor and critics then run as one stacked network, same update.
    ``critic_update(key, state, batch, cfg)`` -- the critics-only minibatch loop of the
        natural-gradient family (NPG/TRPO/CPO/PCPO run it after their actor step).
    ``clip_surrogate_loss``, ``reward_critic_loss``, ``cost_critic_loss``, ``apply_grads``
        (torch ``clip_grad_norm_`` + Adam with the epoch's lr), ``actor_lr(cfg, epoch)``.
    :mod:`exotherm.algos.networks`: ``actor_dist(actor, obs) -> (mean, std)``,
        ``gaussian_log_prob``, ``gaussian_entropy``, ``gaussian_kl``, ``value(critic, obs)``.

Lagrange multipliers (``exotherm.algos.lagrange``, owned by the algorithms developer)
are kept in ``AlgoState.extra`` and updated inside ``update`` once per epoch, before
the policy update, from ``batch.ep_cost`` -- as OmniSafe's ``PPOLag._update``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

# name (OmniSafe spelling) -> module implementing init/update
ALGORITHMS: dict[str, str] = {
    "PPO": "exotherm.algos.ppo",
    "PPOLag": "exotherm.algos.ppo_lag",
    "PCPO": "exotherm.algos.pcpo",
    "FOCOPS": "exotherm.algos.focops",
    "P3O": "exotherm.algos.p3o",
    "CPO": "exotherm.algos.cpo",
    "CPPOPID": "exotherm.algos.cppo_pid",
}


def names() -> tuple[str, ...]:
    """All registered algorithm names."""
    return tuple(ALGORITHMS)


def check_name(name: str) -> str:
    """``name`` if registered, else a ValueError naming it and the known names."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(ALGORITHMS)}")
    return name


def available() -> tuple[str, ...]:
    """Registered algorithms whose module can be imported now."""
    out = []
    for name, mod in ALGORITHMS.items():
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError:
            continue
        out.append(name)
    return tuple(out)


def get(name: str) -> ModuleType:
    """The module of algorithm ``name`` (``init``, ``update``)."""
    check_name(name)
    try:
        return importlib.import_module(ALGORITHMS[name])
    except ModuleNotFoundError as e:
        if e.name == ALGORITHMS[name]:
            raise ValueError(f"algorithm {name!r} is registered but not implemented yet") from e
        raise
