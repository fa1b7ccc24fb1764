"""Algorithm registry and the per-algorithm interface (names as OmniSafe spells them).

Every algorithm is one module ``exotherm.algos.<name>`` and one :class:`AlgoSpec` in
:data:`SPECS` below: its name, module, display name, family, its column in the paper's
Tables 4-5 (or none) and the config keys it has.  Everything else reads the algorithms from
here: the config schema (:mod:`exotherm.algos.config`), the CLI's and the sweep's checks,
``reproduce``'s presets, the report's order and display names and the claims' groups.  The
specs sit here, not in the modules, because the modules import JAX and these readers must
not (``exotherm train --help`` and config validation stay JAX-free).  The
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
        CPPOPID, P3O, FOCOPS) to ``fused_update.minibatch_update``: actor and critics then run
        as one stacked network, same update.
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
from dataclasses import dataclass
from types import ModuleType

#: The families, as OmniSafe 0.5.0 groups its on-policy algorithms (its folder in brackets).
FAMILIES = {
    "unconstrained": "no cost term (base)",
    "lagrangian": "a Lagrange multiplier learned by gradient steps (naive_lagrange)",
    "pid-lagrangian": "a Lagrange multiplier set by a PID controller on the cost (pid_lagrange)",
    "first-order": "a first-order projection in the policy space with a multiplier (first_order)",
    "trust-region": "a trust-region step with the linearised constraint (second_order)",
    "penalty": "an exact penalty of the cost surrogate (penalty_function)",
    "imitation": "supervised imitation of an expert controller on the learner's own states (beyond OmniSafe)",
    "analytic-gradient": "the return's gradient through the differentiable simulator, a Lagrange multiplier "
                         "on the cost (beyond OmniSafe)",
}
#: Groups of algorithm-specific ``algo_cfgs`` keys (see the ``only`` of the fields of
#: :class:`exotherm.algos.config.AlgoCfgs`).
ALGO_KEY_GROUPS = ("clip", "focops", "p3o", "second_order", "imitation", "apg")
#: Kinds of ``lagrange_cfgs`` section (:class:`exotherm.algos.config.LagrangeCfgs`).
LAGRANGE_KINDS = ("lagrange", "pid")


@dataclass(frozen=True)
class AlgoSpec:
    """What the rest of exotherm knows about one algorithm.

    ``algo_keys``: the groups of algorithm-specific ``algo_cfgs`` keys it has (OmniSafe's
    YAML: ``clip`` for the PPO family, ``second_order`` for CPO/PCPO: conjugate gradients and
    no actor optimiser, so ``model_cfgs.actor.lr`` is null); ``lagrange``: the kind of its
    ``lagrange_cfgs`` section, None where it has none (its cost limit is then in ``algo_cfgs``,
    if it has one).  ``paper_column``: its column (1-5) in the paper's Tables 4-5, None for
    the algorithms beyond the paper's five.
    """

    name: str  # OmniSafe's spelling: CLI, config file <name>.yaml, run folders
    module: str  # the module with init/update
    display: str  # in tables and figures
    family: str  # a key of FAMILIES
    paper_column: int | None
    algo_keys: tuple[str, ...] = ()
    lagrange: str | None = None

    def __post_init__(self) -> None:
        if self.family not in FAMILIES:
            raise ValueError(f"AlgoSpec {self.name}: family must be one of {list(FAMILIES)}, got {self.family!r}")
        for g in self.algo_keys:
            if g not in ALGO_KEY_GROUPS:
                raise ValueError(f"AlgoSpec {self.name}: algo_keys must be in {list(ALGO_KEY_GROUPS)}, got {g!r}")
        if self.lagrange is not None and self.lagrange not in LAGRANGE_KINDS:
            raise ValueError(f"AlgoSpec {self.name}: lagrange must be one of {list(LAGRANGE_KINDS)} or None, "
                             f"got {self.lagrange!r}")

    @property
    def constrained(self) -> bool:
        """True for the safe RL algorithms (every family but ``unconstrained`` and ``imitation``)."""
        return self.family not in ("unconstrained", "imitation")

    @property
    def whole_episodes(self) -> bool:
        """DAgger, APG: an epoch simulates whole episodes (``steps_per_epoch`` a multiple of the horizon)."""
        return self.family in ("imitation", "analytic-gradient")

    @property
    def in_paper(self) -> bool:
        """One of the paper's five (Tables 4-5)."""
        return self.paper_column is not None

    @property
    def second_order(self) -> bool:
        """CPO/PCPO: conjugate-gradient actor step, no actor optimiser (``model_cfgs.actor.lr`` null)."""
        return "second_order" in self.algo_keys


#: Every algorithm, in OmniSafe's order (the CLI's, the configs' and ``reproduce``'s order).
SPECS: tuple[AlgoSpec, ...] = (
    AlgoSpec("PPO", "exotherm.algos.ppo", "PPO", "unconstrained", 1, ("clip",)),
    AlgoSpec("PPOLag", "exotherm.algos.ppo_lag", "PPO-Lag", "lagrangian", 2, ("clip",), "lagrange"),
    AlgoSpec("PCPO", "exotherm.algos.pcpo", "PCPO", "trust-region", 5, ("second_order",)),
    AlgoSpec("FOCOPS", "exotherm.algos.focops", "FOCOPS", "first-order", 3, ("clip", "focops"), "lagrange"),
    AlgoSpec("P3O", "exotherm.algos.p3o", "P3O", "penalty", 4, ("clip", "p3o")),
    AlgoSpec("CPO", "exotherm.algos.cpo", "CPO", "trust-region", None, ("second_order",)),
    AlgoSpec("CPPOPID", "exotherm.algos.cppo_pid", "CPPO-PID", "pid-lagrangian", None, ("clip",), "pid"),
)
#: Learners that are not OmniSafe's on-policy RL (no OmniSafe backend, not in ``reproduce``'s RL
#: presets): each has its own engine in its module (DAgger: ``exotherm.algos.dagger.DAggerEngine``,
#: APG: ``exotherm.algos.apg.APGEngine``).
OTHER_SPECS: tuple[AlgoSpec, ...] = (
    AlgoSpec("DAgger", "exotherm.algos.dagger", "DAgger", "imitation", None, ("imitation",)),
    AlgoSpec("APG", "exotherm.algos.apg", "APG", "analytic-gradient", None, ("apg",), "lagrange"),
)
_BY_NAME = {s.name: s for s in SPECS + OTHER_SPECS}


def rl_names() -> tuple[str, ...]:
    """The RL algorithms' names (OmniSafe's), in registry order."""
    return tuple(s.name for s in SPECS)


def all_names() -> tuple[str, ...]:
    """Every trainable algorithm: the RL ones, then :data:`OTHER_SPECS`."""
    return tuple(_BY_NAME)


def check_name(name: str) -> str:
    """``name`` if registered, else a ValueError naming it and the known names."""
    if name not in _BY_NAME:
        raise ValueError(f"unknown algorithm {name!r}; known: {', '.join(_BY_NAME)}")
    return name


def spec(name: str) -> AlgoSpec:
    """The :class:`AlgoSpec` of ``name`` (ValueError if unknown)."""
    return _BY_NAME[check_name(name)]


def paper_five() -> tuple[str, ...]:
    """The paper's five algorithms, in registry order."""
    return tuple(s.name for s in SPECS if s.in_paper)


def beyond_paper() -> tuple[str, ...]:
    """The algorithms exotherm adds to the paper's five, in registry order."""
    return tuple(s.name for s in SPECS if not s.in_paper)


def table_order() -> tuple[str, ...]:
    """Report order: the paper's five as in its Tables 4-5, then the others in registry order."""
    return tuple(s.name for s in sorted(SPECS, key=lambda s: (not s.in_paper, s.paper_column or 0)))


def get(name: str) -> ModuleType:
    """The module of algorithm ``name`` (``init``, ``update``)."""
    return importlib.import_module(spec(name).module)
