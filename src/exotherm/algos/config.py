"""The algorithms' own config sections, with OmniSafe 0.5.0's key names and layout.

``algo_cfgs`` (:class:`AlgoCfgs`), ``model_cfgs`` (:class:`ModelCfgs`: the actor and critic
networks) and ``lagrange_cfgs`` (:class:`LagrangeCfgs`).  Each algorithm has exactly the keys
OmniSafe gives it: a key's ``only`` names the :data:`~exotherm.algos.registry.ALGO_KEY_GROUPS`
or :data:`~exotherm.algos.registry.LAGRANGE_KINDS` that have it (``clip`` for the PPO family and
FOCOPS, not for PCPO/CPO; ``cost_limit`` in ``algo_cfgs`` for PCPO, CPO and P3O, in
``lagrange_cfgs`` for PPOLag, FOCOPS and CPPOPID).  The run config that holds these sections
with the training, logger, shield and env sections, its YAML files and ``--set`` overrides are
:mod:`exotherm.runconfig`.

exotherm's additions to OmniSafe's keys (optional, OmniSafe's behaviour as the default):
``algo_cfgs.reward_normalize_mode`` / ``cost_normalize_mode`` (``"omnisafe"``: running mean/std,
centred; ``"scale"``: SB3 VecNormalize's rule, divide by the running std of the discounted
return) and, for PCPO and CPO, ``algo_cfgs.line_search_mode`` (``"omnisafe"``: a non-finite KL
repeats the same trial; ``"corrected"``: it counts as a rejected trial).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from exotherm.schema import (
    NONNEG,
    POS,
    PROB,
    Invalid,
    boolean,
    choice,
    int_list,
    integer,
    key,
    null,
    number,
    positive_pair,
    section,
)

LAMBDA_OPTIMIZERS = ("Adam", "SGD")
ACTIVATIONS = ("identity", "relu", "sigmoid", "softplus", "tanh")  # OmniSafe's Activation
INIT_MODES = ("kaiming_uniform", "xavier_normal", "glorot", "xavier_uniform", "orthogonal")
ACTOR_TYPES = ("gaussian_learning",)
ADV_METHODS = ("gae",)  # OmniSafe also has gae-rtg, vtrace, plain; exotherm implements GAE only
NORMALIZE_MODES = ("omnisafe", "scale")  # exotherm.algos.normalize.MODES (not imported: no JAX here)
LINE_SEARCH_MODES = ("omnisafe", "corrected")

#: Where the cost limit sits in a config, in the order looked up (as in OmniSafe).
COST_LIMIT_KEYS = ("lagrange_cfgs.cost_limit", "algo_cfgs.cost_limit")

CLIP, FOCOPS, P3O, SECOND, IMIT = ("clip",), ("focops",), ("p3o",), ("second_order",), ("imitation",)
APG = ("apg",)
LAG, PID, BOTH = ("lagrange",), ("pid",), ("lagrange", "pid")
_FVP_NULL = null("OmniSafe's fvp_obs is unused")


def _dir_or_null(v: Any) -> Any:
    if v is not None and (not isinstance(v, str) or not v):
        raise Invalid("must be a folder path or null")
    return v


@dataclass(frozen=True, kw_only=True)
class AlgoCfgs:
    # common to all on-policy algorithms of OmniSafe
    steps_per_epoch: int = key(integer(1))
    update_iters: int = key(integer(1))
    batch_size: int = key(integer(1))
    target_kl: float = key(POS)
    entropy_coef: float = key(PROB)
    reward_normalize: bool = key(boolean)
    cost_normalize: bool = key(boolean)
    obs_normalize: bool = key(boolean)
    kl_early_stop: bool = key(boolean)
    use_max_grad_norm: bool = key(boolean)
    max_grad_norm: float = key(POS)
    use_critic_norm: bool = key(boolean)
    critic_norm_coef: float = key(NONNEG)
    gamma: float = key(PROB)
    cost_gamma: float = key(PROB)
    lam: float = key(PROB)
    lam_c: float = key(PROB)
    adv_estimation_method: str = key(choice(ADV_METHODS))
    standardized_rew_adv: bool = key(boolean)
    standardized_cost_adv: bool = key(boolean)
    penalty_coef: float = key(PROB)
    use_cost: bool = key(boolean)
    # exotherm's additions: "omnisafe" (centre + scale) or "scale" (SB3 VecNormalize)
    reward_normalize_mode: str = key(choice(NORMALIZE_MODES), "omnisafe", extension="omnisafe")
    cost_normalize_mode: str = key(choice(NORMALIZE_MODES), "omnisafe", extension="omnisafe")
    # algorithm-specific (None where the algorithm has no such key; field order = file order)
    clip: float | None = key(NONNEG, None, only=CLIP)  # PPO, PPOLag, FOCOPS, P3O, CPPOPID
    focops_eta: float | None = key(POS, None, only=FOCOPS)
    focops_lam: float | None = key(POS, None, only=FOCOPS)
    kappa: float | None = key(NONNEG, None, only=P3O)
    cg_damping: float | None = key(NONNEG, None, only=SECOND)  # PCPO, CPO
    cg_iters: int | None = key(integer(1), None, only=SECOND)
    fvp_obs: None = key(_FVP_NULL, None, only=SECOND)  # present in OmniSafe's YAML, unused by its code
    cost_limit: float | None = key(NONNEG, None, only=P3O + SECOND)  # PCPO, CPO, P3O
    fvp_sample_freq: int | None = key(integer(1), None, only=SECOND)
    # exotherm's addition for PCPO, CPO: "omnisafe" or "corrected"
    line_search_mode: str | None = key(choice(LINE_SEARCH_MODES), None, only=SECOND, extension="omnisafe")
    # DAgger (exotherm.algos.dagger): the expert's `exotherm oracle` folder, the rounds the expert drives,
    # and whether the policy's input has the jump detector's flag (exotherm.task.jump)
    oracle: str | None = key(_dir_or_null, None, only=IMIT)
    expert_rounds: int | None = key(integer(0), None, only=IMIT)
    observe_jump: bool = key(boolean, False, extension=False)  # every algorithm; on-policy: envs.jump_flag
    # APG (exotherm.algos.apg): steps per window of the gradient (stopped between windows) and the RK4
    # substeps of the integrator the gradient is taken through
    truncation_length: int | None = key(integer(1), None, only=APG)
    grad_substeps: int | None = key(integer(1), None, only=APG)


@dataclass(frozen=True)
class NetCfgs:
    hidden_sizes: tuple[int, ...] = key(int_list(1))
    activation: str = key(choice(ACTIVATIONS))
    lr: float | None = key(POS)  # null only for the actor of PCPO/CPO (exotherm.runconfig)


@dataclass(frozen=True)
class ModelCfgs:
    weight_initialization_mode: str = key(choice(INIT_MODES))
    actor_type: str = key(choice(ACTOR_TYPES))
    linear_lr_decay: bool = key(boolean)
    exploration_noise_anneal: bool = key(boolean)
    std_range: tuple[float, float] = key(positive_pair)
    actor: NetCfgs = section(NetCfgs)
    critic: NetCfgs = section(NetCfgs)


@dataclass(frozen=True, kw_only=True)
class LagrangeCfgs:
    # PID Lagrangian (CPPOPID); field order = file order of both kinds
    pid_kp: float | None = key(NONNEG, None, only=PID)
    pid_ki: float | None = key(NONNEG, None, only=PID)
    pid_kd: float | None = key(NONNEG, None, only=PID)
    pid_d_delay: int | None = key(integer(1), None, only=PID)
    pid_delta_p_ema_alpha: float | None = key(number(0.0, 1.0, hi_open=True), None, only=PID)
    pid_delta_d_ema_alpha: float | None = key(number(0.0, 1.0, hi_open=True), None, only=PID)
    sum_norm: bool | None = key(boolean, None, only=PID)
    diff_norm: bool | None = key(boolean, None, only=PID)
    cost_limit: float = key(NONNEG, only=BOTH)
    penalty_max: float | None = key(POS, None, only=PID)
    lagrangian_multiplier_init: float = key(NONNEG, only=BOTH)
    # Lagrange (PPOLag, FOCOPS)
    lambda_lr: float | None = key(POS, None, only=LAG)
    lambda_optimizer: str | None = key(choice(LAMBDA_OPTIMIZERS), None, only=LAG)
    lagrangian_upper_bound: float | None = key(number(0.0, lo_open=True, optional=True), None, only=LAG,
                                                if_missing=None)

