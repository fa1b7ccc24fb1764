"""Training configurations: one YAML per algorithm, loaded into a frozen, validated dataclass.

    cfg = load_config("PPOLag", overrides={"algo_cfgs.clip": "0.2"})
    cfg.algo_cfgs.clip, cfg.model_cfgs.actor.hidden_sizes, cfg.lagrange_cfgs.cost_limit
    to_dict(cfg)            # the resolved config as plain YAML-able data

The YAML files (``exotherm/configs/<ALGO>.yaml``, shipped as package data; the
repository's ``configs/`` points at the same directory) use OmniSafe 0.5.0's
key names and section layout (``train_cfgs``, ``algo_cfgs``, ``model_cfgs``,
``lagrange_cfgs``, ``logger_cfgs``), without OmniSafe's ``defaults:`` wrapper,
plus ``env_cfgs`` (``task``: :class:`~exotherm.task.config.TaskConfig` fields,
``model``: :class:`~exotherm.model.params.CSTRParams` fields).  Each algorithm
has exactly the keys OmniSafe gives it (for example ``clip`` exists for the PPO
family and FOCOPS but not for PCPO/CPO, and ``cost_limit`` sits in
``algo_cfgs`` for PCPO, CPO and P3O but in ``lagrange_cfgs`` for PPOLag,
FOCOPS and CPPOPID, as in OmniSafe); a key of another algorithm is an unknown
key.  Attributes of keys an algorithm does not have read ``None``;
``cfg.cost_limit`` gives the cost limit wherever it lives (:data:`COST_LIMIT_KEYS`, and the
alias :data:`COST_LIMIT_ALIAS` of sweeps and ``reproduce --set``: :func:`resolve_alias`).

Each key is declared once, as a field of its section's dataclass with its check next to
it (:func:`_key`: the check, which algorithms have it, whether a file may leave it out);
which keys an algorithm has follows from its :class:`~exotherm.algos.registry.AlgoSpec`
(``algo_keys``, ``lagrange``).

Keys exotherm adds to OmniSafe's (:data:`EXTENSIONS`, not in the packaged YAML files,
optional, with OmniSafe's behaviour as the default):
``algo_cfgs.reward_normalize_mode`` / ``algo_cfgs.cost_normalize_mode`` (``"omnisafe"``:
running mean/std, centred; ``"scale"``: SB3 VecNormalize's rule, divide by the running std
of the discounted return) and, for PCPO and CPO, ``algo_cfgs.line_search_mode``
(``"omnisafe"``: a non-finite KL repeats the same trial; ``"corrected"``: it counts as a
rejected trial).  :func:`to_dict` writes them only where they differ from the default, so
a default config resolves to the same text as before they existed.

The section ``shield_cfgs`` (exotherm's, every algorithm; see docs/control.md "Shielded
training") switches on the JAX shield in the training loop: ``enabled`` (false),
``margin`` [K] (1.0: the worst-case margin a shielded successor keeps), ``noise_sigmas``
(3.0: the box of measurements around the one seen that must all allow the action, in noise
standard deviations), ``penalty`` (0.0: cost charged per intervention).  Its keys are
extensions: optional, and :func:`to_dict` leaves the section out while it is at its defaults.

Validation is done on load: an unknown key, a missing key, a wrong type or an
out-of-range value raises :class:`ValueError` naming the dotted key
(``"algo_cfgs.clip must be a number >= 0, got -1"``).  Overrides are dotted
``key=value`` pairs whose value is parsed as a YAML scalar/flow value (``0.2``
float, ``40`` int, ``true`` bool, ``[64, 64]`` list, ``null``), with
exponent-only floats such as ``6e6`` or ``1e-3`` read as numbers too.  An int
is accepted where a float is expected, and an integral float (``6e6``) where
an int is expected.

Only the standard library, PyYAML and exotherm's own model/task configs are
imported here (no JAX), so the CLI can load and validate quickly.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from exotherm.algos import registry
from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

ALGORITHMS = registry.names()  # exotherm.algos.registry owns the list
SECTIONS = ("train_cfgs", "algo_cfgs", "model_cfgs", "lagrange_cfgs", "logger_cfgs", "env_cfgs", "shield_cfgs")

#: The OmniSafe release whose configs/on-policy/*.yaml the defaults come from.
OMNISAFE_VERSION = "0.5.0"
OMNISAFE_COMMIT = "acf201a3022b66e27d1ed6b9c3657190b84a1768"  # tag v0.5.0

LAMBDA_OPTIMIZERS = ("Adam", "SGD")
ACTIVATIONS = ("identity", "relu", "sigmoid", "softplus", "tanh")  # OmniSafe's Activation
INIT_MODES = ("kaiming_uniform", "xavier_normal", "glorot", "xavier_uniform", "orthogonal")
ACTOR_TYPES = ("gaussian_learning",)
ADV_METHODS = ("gae",)  # OmniSafe also has gae-rtg, vtrace, plain; exotherm implements GAE only
DEVICES = ("cpu", "gpu", "auto")
NORMALIZE_MODES = ("omnisafe", "scale")  # exotherm.algos.normalize.MODES (not imported: no JAX here)
LINE_SEARCH_MODES = ("omnisafe", "corrected")

#: The alias of the cost limit in ``reproduce --set`` and sweep specs, and where it sits in a
#: config (the first of these sections the algorithm has: as in OmniSafe, ``lagrange_cfgs``
#: for PPOLag, FOCOPS and CPPOPID, ``algo_cfgs`` for PCPO, CPO and P3O).
COST_LIMIT_ALIAS = "cost_limit"
COST_LIMIT_KEYS = ("lagrange_cfgs.cost_limit", "algo_cfgs.cost_limit")
_COST_LIMIT_PATHS = tuple(tuple(k.split(".")) for k in COST_LIMIT_KEYS)


def config_dir() -> Path:
    """The directory of the packaged YAML files (``exotherm/configs``)."""
    return Path(__file__).resolve().parent.parent / "configs"


# ----------------------------------------------------------------------------- field checks

_NUM_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Bad(Exception):
    """A value failed its check; the message completes ``<dotted key> ...``."""


def _float(lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False, optional: bool = False) -> Callable[[Any], Any]:
    def desc() -> str:
        parts = []
        if lo is not None:
            parts.append(f"{'>' if lo_open else '>='} {lo}")
        if hi is not None:
            parts.append(f"{'<' if hi_open else '<='} {hi}")
        s = "a finite number" + (" " + " and ".join(parts) if parts else "")
        return s + (" or null" if optional else "")

    def check(v: Any) -> Any:
        if v is None and optional:
            return None
        if not _is_num(v) or not math.isfinite(v):
            raise _Bad(f"must be {desc()}")
        v = float(v)
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise _Bad(f"must be {desc()}")
        if hi is not None and (v >= hi if hi_open else v > hi):
            raise _Bad(f"must be {desc()}")
        return v

    return check


def _int(lo: int | None = None) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if isinstance(v, float) and math.isfinite(v) and v.is_integer():
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool):
            raise _Bad("must be an integer" + (f" >= {lo}" if lo is not None else ""))
        if lo is not None and v < lo:
            raise _Bad(f"must be an integer >= {lo}")
        return v

    return check


def _bool(v: Any) -> Any:
    if not isinstance(v, bool):
        raise _Bad("must be a bool (true/false)")
    return v


def _choice(options: tuple[str, ...], optional: bool = False) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if v is None and optional:
            return None
        if not isinstance(v, str) or v not in options:
            raise _Bad(f"must be one of {list(options)}" + (" or null" if optional else ""))
        return v

    return check


def _str(v: Any) -> Any:
    if not isinstance(v, str) or not v:
        raise _Bad("must be a non-empty string")
    return v


def _null(v: Any) -> Any:
    if v is not None:
        raise _Bad("must be null (OmniSafe's fvp_obs is unused)")
    return None


def _int_list(lo: int, distinct: bool = False) -> Callable[[Any], Any]:
    def check(v: Any) -> Any:
        if not isinstance(v, (list, tuple)) or not v:
            raise _Bad(f"must be a non-empty list of integers >= {lo}")
        out = []
        for x in v:
            if isinstance(x, float) and x.is_integer():
                x = int(x)
            if not isinstance(x, int) or isinstance(x, bool) or x < lo:
                raise _Bad(f"must be a non-empty list of integers >= {lo}")
            out.append(x)
        if distinct and len(set(out)) != len(out):
            raise _Bad("must not repeat a value")
        return tuple(out)

    return check


def _std_range(v: Any) -> Any:
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(_is_num(x) and math.isfinite(x) and x > 0 for x in v)):
        raise _Bad("must be a pair [start, end] of numbers > 0")
    return (float(v[0]), float(v[1]))


_PROB = _float(0.0, 1.0)
_POS = _float(0.0, lo_open=True)
_NONNEG = _float(0.0)


def _key(check: Callable[[Any], Any], default: Any = dataclasses.MISSING, *, only: tuple[str, ...] | None = None,
         if_missing: Any = dataclasses.MISSING, extension: Any = dataclasses.MISSING) -> Any:
    """A config key: a dataclass field with its check next to it.

    ``only``: the :data:`~exotherm.algos.registry.ALGO_KEY_GROUPS` (``algo_cfgs``) or
    :data:`~exotherm.algos.registry.LAGRANGE_KINDS` (``lagrange_cfgs``) that have the key (None:
    every algorithm with the section).  ``if_missing``: the value of a key a file may leave out
    (default: the key is required).  ``extension``: one of exotherm's additions to OmniSafe's keys,
    optional with this value as the default (OmniSafe's behaviour) and left out of
    :func:`to_dict` while it holds it.
    """
    if extension is not dataclasses.MISSING:
        if_missing = extension
    meta = {"check": check, "only": only, "if_missing": if_missing, "extension": extension}
    return dataclasses.field(default=default, metadata=meta)


def _section(cls: type) -> Any:
    """A nested section (a dataclass of keys), required."""
    return dataclasses.field(metadata={"section": cls})


# ----------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class TrainCfgs:
    total_steps: int = _key(_int(1))
    seeds: tuple[int, ...] = _key(_int_list(0, distinct=True))  # exotherm: the protocol's seeds (Table 3: 9)
    device: str = _key(_choice(DEVICES), "cpu")
    vector_env_nums: int = _key(_int(1), 1)


_CLIP, _FOCOPS, _P3O, _SECOND, _IMIT = ("clip",), ("focops",), ("p3o",), ("second_order",), ("imitation",)


def _dir_or_null(v: Any) -> Any:
    if v is not None and (not isinstance(v, str) or not v):
        raise _Bad("must be a folder path or null")
    return v


@dataclass(frozen=True, kw_only=True)
class AlgoCfgs:
    # common to all on-policy algorithms of OmniSafe
    steps_per_epoch: int = _key(_int(1))
    update_iters: int = _key(_int(1))
    batch_size: int = _key(_int(1))
    target_kl: float = _key(_POS)
    entropy_coef: float = _key(_PROB)
    reward_normalize: bool = _key(_bool)
    cost_normalize: bool = _key(_bool)
    obs_normalize: bool = _key(_bool)
    kl_early_stop: bool = _key(_bool)
    use_max_grad_norm: bool = _key(_bool)
    max_grad_norm: float = _key(_POS)
    use_critic_norm: bool = _key(_bool)
    critic_norm_coef: float = _key(_NONNEG)
    gamma: float = _key(_PROB)
    cost_gamma: float = _key(_PROB)
    lam: float = _key(_PROB)
    lam_c: float = _key(_PROB)
    adv_estimation_method: str = _key(_choice(ADV_METHODS))
    standardized_rew_adv: bool = _key(_bool)
    standardized_cost_adv: bool = _key(_bool)
    penalty_coef: float = _key(_PROB)
    use_cost: bool = _key(_bool)
    # exotherm's additions: "omnisafe" (centre + scale) or "scale" (SB3 VecNormalize)
    reward_normalize_mode: str = _key(_choice(NORMALIZE_MODES), "omnisafe", extension="omnisafe")
    cost_normalize_mode: str = _key(_choice(NORMALIZE_MODES), "omnisafe", extension="omnisafe")
    # algorithm-specific (None where the algorithm has no such key; field order = file order)
    clip: float | None = _key(_NONNEG, None, only=_CLIP)  # PPO, PPOLag, FOCOPS, P3O, CPPOPID
    focops_eta: float | None = _key(_POS, None, only=_FOCOPS)
    focops_lam: float | None = _key(_POS, None, only=_FOCOPS)
    kappa: float | None = _key(_NONNEG, None, only=_P3O)
    cg_damping: float | None = _key(_NONNEG, None, only=_SECOND)  # PCPO, CPO
    cg_iters: int | None = _key(_int(1), None, only=_SECOND)
    fvp_obs: None = _key(_null, None, only=_SECOND)  # present in OmniSafe's YAML, unused by its code
    cost_limit: float | None = _key(_NONNEG, None, only=_P3O + _SECOND)  # PCPO, CPO, P3O
    fvp_sample_freq: int | None = _key(_int(1), None, only=_SECOND)
    # exotherm's addition for PCPO, CPO: "omnisafe" or "corrected"
    line_search_mode: str | None = _key(_choice(LINE_SEARCH_MODES), None, only=_SECOND, extension="omnisafe")
    # DAgger (exotherm.algos.dagger): the expert's `exotherm oracle` folder, the rounds the expert drives,
    # and whether the policy's input has the jump detector's flag (exotherm.task.jump)
    oracle: str | None = _key(_dir_or_null, None, only=_IMIT)
    expert_rounds: int | None = _key(_int(0), None, only=_IMIT)
    observe_jump: bool | None = _key(_bool, None, only=_IMIT)


@dataclass(frozen=True)
class NetCfgs:
    hidden_sizes: tuple[int, ...] = _key(_int_list(1))
    activation: str = _key(_choice(ACTIVATIONS))
    lr: float | None = _key(_POS)  # null only for the actor of PCPO/CPO (see _schema)


@dataclass(frozen=True)
class ModelCfgs:
    weight_initialization_mode: str = _key(_choice(INIT_MODES))
    actor_type: str = _key(_choice(ACTOR_TYPES))
    linear_lr_decay: bool = _key(_bool)
    exploration_noise_anneal: bool = _key(_bool)
    std_range: tuple[float, float] = _key(_std_range)
    actor: NetCfgs = _section(NetCfgs)
    critic: NetCfgs = _section(NetCfgs)


_LAG, _PID, _BOTH = ("lagrange",), ("pid",), ("lagrange", "pid")


@dataclass(frozen=True, kw_only=True)
class LagrangeCfgs:
    # PID Lagrangian (CPPOPID); field order = file order of both kinds
    pid_kp: float | None = _key(_NONNEG, None, only=_PID)
    pid_ki: float | None = _key(_NONNEG, None, only=_PID)
    pid_kd: float | None = _key(_NONNEG, None, only=_PID)
    pid_d_delay: int | None = _key(_int(1), None, only=_PID)
    pid_delta_p_ema_alpha: float | None = _key(_float(0.0, 1.0, hi_open=True), None, only=_PID)
    pid_delta_d_ema_alpha: float | None = _key(_float(0.0, 1.0, hi_open=True), None, only=_PID)
    sum_norm: bool | None = _key(_bool, None, only=_PID)
    diff_norm: bool | None = _key(_bool, None, only=_PID)
    cost_limit: float = _key(_NONNEG, only=_BOTH)
    penalty_max: float | None = _key(_POS, None, only=_PID)
    lagrangian_multiplier_init: float = _key(_NONNEG, only=_BOTH)
    # Lagrange (PPOLag, FOCOPS)
    lambda_lr: float | None = _key(_POS, None, only=_LAG)
    lambda_optimizer: str | None = _key(_choice(LAMBDA_OPTIMIZERS), None, only=_LAG)
    lagrangian_upper_bound: float | None = _key(_float(0.0, lo_open=True, optional=True), None, only=_LAG,
                                                if_missing=None)


@dataclass(frozen=True)
class LoggerCfgs:
    use_tensorboard: bool = _key(_bool)
    save_model_freq: int = _key(_int(1))
    log_dir: str = _key(_str)
    window_lens: int = _key(_int(1))


@dataclass(frozen=True)
class ShieldCfgs:
    """The JAX shield in the training loop (exotherm's; off by default)."""

    enabled: bool = _key(_bool, False, extension=False)
    margin: float = _key(_NONNEG, 1.0, extension=1.0)  # [K] worst-case margin to T_hard a shielded successor keeps
    # the shield checks every measurement within this many noise sigmas of the one seen
    noise_sigmas: float = _key(_NONNEG, 3.0, extension=3.0)
    penalty: float = _key(_NONNEG, 0.0, extension=0.0)  # cost charged in every step the shield changes the action
    # the DP's set the shield reads a_max from: "windowed" (S_t of the task's jump window, the step counted) or
    # "robust" (time-blind, the jump at any step: the shield of the runs trained before the window-aware set)
    safe_set: str = _key(_choice(("windowed", "robust")), "windowed", extension="windowed")


@dataclass(frozen=True)
class EnvCfgs:
    task: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    model: CSTRParams = dataclasses.field(default_factory=CSTRParams)

    def env_params(self) -> Any:
        """The JAX environment's static :class:`~exotherm.envs.jax_env.EnvParams`."""
        from exotherm.envs.jax_env import EnvParams

        return EnvParams(model=self.model, task=self.task)


@dataclass(frozen=True)
class Config:
    """A resolved, validated training configuration (frozen and hashable: usable as a jit static)."""

    algo: str
    seed: int
    train_cfgs: TrainCfgs
    algo_cfgs: AlgoCfgs
    model_cfgs: ModelCfgs
    logger_cfgs: LoggerCfgs
    lagrange_cfgs: LagrangeCfgs | None = None
    env_cfgs: EnvCfgs = dataclasses.field(default_factory=EnvCfgs)
    shield_cfgs: ShieldCfgs = dataclasses.field(default_factory=ShieldCfgs)

    @property
    def cost_limit(self) -> float | None:
        """The cost limit d, from ``lagrange_cfgs`` or ``algo_cfgs`` (None for PPO)."""
        limits = (getattr(getattr(self, section), key, None) for section, key in _COST_LIMIT_PATHS)
        return next((float(v) for v in limits if v is not None), None)

    @property
    def epochs(self) -> int:
        """Number of epochs, ``total_steps // steps_per_epoch`` as OmniSafe computes it."""
        return self.train_cfgs.total_steps // self.algo_cfgs.steps_per_epoch


_SECTION_TYPES: dict[str, type] = {"train_cfgs": TrainCfgs, "algo_cfgs": AlgoCfgs, "model_cfgs": ModelCfgs,
                                   "lagrange_cfgs": LagrangeCfgs, "logger_cfgs": LoggerCfgs,
                                   "shield_cfgs": ShieldCfgs}
#: Sections a file may leave out (every key an extension): read as their defaults.
_OPTIONAL_SECTIONS = ("shield_cfgs",)


def _keys_of(cls: type, groups: frozenset[str]) -> dict[str, Any]:
    """The keys of section ``cls`` that an algorithm with key ``groups`` has: name -> check or subsection."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if "section" in f.metadata:
            out[f.name] = _keys_of(f.metadata["section"], groups)
        elif f.metadata["only"] is None or groups & set(f.metadata["only"]):
            out[f.name] = f.metadata["check"]
    return out


def _field_meta(cls: type, prefix: tuple[str, ...]) -> dict[tuple[str, ...], Any]:
    """dotted path -> field metadata of every key below section ``cls``."""
    out: dict[tuple[str, ...], Any] = {}
    for f in dataclasses.fields(cls):
        if "section" in f.metadata:
            out.update(_field_meta(f.metadata["section"], (*prefix, f.name)))
        else:
            out[(*prefix, f.name)] = f.metadata
    return out


_META = {path: m for name, cls in _SECTION_TYPES.items() for path, m in _field_meta(cls, (name,)).items()}
#: exotherm's additions to OmniSafe's keys (dotted path -> default): optional on load, and left
#: out of :func:`to_dict` while they hold the default (OmniSafe's behaviour).
EXTENSIONS: dict[tuple[str, ...], str] = {
    path: m["extension"] for path, m in _META.items() if m["extension"] is not dataclasses.MISSING}
#: Keys that may be left out of a YAML file, with the value they then take.
_OPTIONAL: dict[tuple[str, ...], Any] = {
    **{path: m["if_missing"] for path, m in _META.items() if m["if_missing"] is not dataclasses.MISSING},
    ("env_cfgs",): {}}


def _schema(algo: str) -> dict[str, Any]:
    """The keys (with their checks) that ``algo`` has, section by section (from its registry spec)."""
    spec = registry.spec(algo)
    groups = frozenset(spec.algo_keys) | ({spec.lagrange} if spec.lagrange else frozenset())
    schema: dict[str, Any] = {"algo": _choice(registry.all_names()), "seed": _int(0)}
    for name, cls in _SECTION_TYPES.items():
        if name != "lagrange_cfgs" or spec.lagrange is not None:
            schema[name] = _keys_of(cls, groups)
    if spec.second_order:  # no actor optimiser (OmniSafe's CPO/PCPO YAML: actor lr null)
        schema["model_cfgs"]["actor"]["lr"] = _float(0.0, lo_open=True, optional=True)
    schema["env_cfgs"] = "env"
    return schema


def cost_limit_key(algo: str) -> str | None:
    """The dotted key :data:`COST_LIMIT_ALIAS` stands for in ``algo``'s config (None: unconstrained)."""
    schema = _schema(algo)
    return next((f"{s}.{k}" for s, k in _COST_LIMIT_PATHS if k in schema.get(s, {})), None)


def resolve_alias(algo: str, key: str) -> str | None:
    """The dotted key ``key`` (a dotted key or :data:`COST_LIMIT_ALIAS`) stands for in ``algo``'s config.

    None where ``algo`` has no such key (``cost_limit`` for PPO); the key is not checked otherwise.
    """
    return cost_limit_key(algo) if key == COST_LIMIT_ALIAS else key


def cost_limit_in(data: Mapping[str, Any]) -> float | None:
    """The cost limit of a config mapping (a run folder's ``config.yaml``), wherever it sits; None if none."""
    limits = ((data.get(section) or {}).get(key) for section, key in _COST_LIMIT_PATHS)
    return next((float(v) for v in limits if v is not None), None)


# ----------------------------------------------------------------------------- loading


def _check_section(data: Any, schema: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    if not isinstance(data, Mapping):
        raise ValueError(f"{prefix} must be a mapping, got {data!r}")
    for key in data:
        if key not in schema:
            raise ValueError(f"unknown key {prefix}.{key}; valid keys of {prefix}: {sorted(schema)}")
    out: dict[str, Any] = {}
    for key, check in schema.items():
        dotted = f"{prefix}.{key}" if prefix else key
        path = tuple(dotted.split("."))
        if key not in data:
            if path in _OPTIONAL:
                out[key] = _OPTIONAL[path]
                continue
            raise ValueError(f"missing key {dotted}")
        if isinstance(check, Mapping):
            out[key] = _check_section(data[key], check, dotted)
            continue
        try:
            out[key] = check(data[key])
        except _Bad as e:
            raise ValueError(f"{dotted} {e}, got {data[key]!r}") from None
    return out


def _env_cfgs(data: Any) -> EnvCfgs:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ValueError(f"env_cfgs must be a mapping, got {data!r}")
    for key in data:
        if key not in ("task", "model"):
            raise ValueError(f"unknown key env_cfgs.{key}; valid keys of env_cfgs: ['model', 'task']")
    built = {}
    for key, cls in (("task", TaskConfig), ("model", CSTRParams)):
        sub = data.get(key) or {}
        if not isinstance(sub, Mapping):
            raise ValueError(f"env_cfgs.{key} must be a mapping, got {sub!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        for name in sub:
            if name not in names:
                raise ValueError(f"unknown key env_cfgs.{key}.{name}; valid keys: {sorted(names)}")
        try:
            built[key] = cls(**sub)
        except (TypeError, ValueError) as e:
            msg = str(e).replace(f"{cls.__name__}.", f"env_cfgs.{key}.")
            raise ValueError(msg) from None
    return EnvCfgs(**built)


def _cross_checks(c: Config) -> None:
    a, t = c.algo_cfgs, c.train_cfgs
    if a.batch_size > a.steps_per_epoch:
        raise ValueError(
            f"algo_cfgs.batch_size must be <= algo_cfgs.steps_per_epoch ({a.steps_per_epoch}), "
            f"got {a.batch_size}"
        )
    if a.steps_per_epoch % t.vector_env_nums:
        raise ValueError(
            f"algo_cfgs.steps_per_epoch must be divisible by train_cfgs.vector_env_nums "
            f"({t.vector_env_nums}), got {a.steps_per_epoch}"
        )
    if t.total_steps < a.steps_per_epoch:
        raise ValueError(
            f"train_cfgs.total_steps must be >= algo_cfgs.steps_per_epoch ({a.steps_per_epoch}), "
            f"got {t.total_steps}"
        )
    for what in ("reward", "cost"):
        mode = getattr(a, f"{what}_normalize_mode")
        if mode != "omnisafe" and not getattr(a, f"{what}_normalize"):
            raise ValueError(f"algo_cfgs.{what}_normalize_mode={mode} needs algo_cfgs.{what}_normalize: true")


def _build(cls: type, checked: Mapping[str, Any]) -> Any:
    """The section dataclass ``cls`` of checked values (nested sections built too)."""
    nested = {f.name: f.metadata["section"] for f in dataclasses.fields(cls) if "section" in f.metadata}
    return cls(**{k: _build(nested[k], v) if k in nested else v for k, v in checked.items()})


def from_dict(algo: str, data: Mapping[str, Any]) -> Config:
    """Validate a complete config mapping (as read from YAML) for ``algo``."""
    registry.check_name(algo)
    if not isinstance(data, Mapping):
        raise ValueError(f"a config must be a mapping, got {type(data).__name__}")
    schema = _schema(algo)
    for key in data:
        if key not in schema:
            hint = " (not a key of this algorithm)" if key in SECTIONS else ""
            raise ValueError(f"unknown key {key}{hint}; valid top-level keys for {algo}: {sorted(schema)}")
    if data.get("algo", algo) != algo:
        raise ValueError(f"algo must be {algo!r} for this config, got {data.get('algo')!r}")
    top = {k: v for k, v in schema.items() if k in ("algo", "seed")}
    flat = _check_section({"algo": algo, "seed": data.get("seed", 0)}, top, "").copy()
    sections = {}
    for name in ("train_cfgs", "algo_cfgs", "model_cfgs", "logger_cfgs", "lagrange_cfgs", *_OPTIONAL_SECTIONS):
        if name not in schema:
            continue
        if name not in data and name not in _OPTIONAL_SECTIONS:
            raise ValueError(f"missing key {name}")
        given = data.get(name)
        sections[name] = _check_section({} if given is None else given, schema[name], name)
    cfg = Config(algo=flat["algo"], seed=flat["seed"], env_cfgs=_env_cfgs(data.get("env_cfgs")),
                 **{name: _build(_SECTION_TYPES[name], checked) for name, checked in sections.items()})
    _cross_checks(cfg)
    return cfg


def parse_value(text: str) -> Any:
    """A command-line value with YAML typing (plus ``6e6``-style floats, which YAML 1.1 reads as str)."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"cannot parse value {text!r}: {e}") from None
    if isinstance(value, str) and _NUM_RE.match(value.strip()):
        return float(value)
    return value


def parse_overrides(items: Mapping[str, Any] | list[str] | None) -> dict[str, Any]:
    """``{"a.b": "1"}`` or ``["a.b=1"]`` to ``{"a.b": 1}`` (string values parsed with YAML typing)."""
    if not items:
        return {}
    if not isinstance(items, Mapping):
        pairs = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                raise ValueError(f"an override must look like section.key=value, got {item!r}")
            pairs[key.strip()] = value
        items = pairs
    return {k: parse_value(v) if isinstance(v, str) else v for k, v in items.items()}


def _apply_override(data: dict[str, Any], dotted: str, value: Any, schema: Mapping[str, Any]) -> None:
    parts = dotted.split(".")
    if not all(parts):
        raise ValueError(f"malformed override key {dotted!r}")
    node: Any = data
    spec: Any = schema
    for i, part in enumerate(parts[:-1]):
        here = ".".join(parts[: i + 1])
        if spec == "env":  # env_cfgs.task.<field> / env_cfgs.model.<field>: checked when built
            spec = None
        elif spec is not None:
            if not isinstance(spec, Mapping) or part not in spec or not isinstance(spec[part], (Mapping, str)):
                raise ValueError(f"unknown key {here} (in override {dotted}={value!r})")
            spec = spec[part]
        child = node.get(part)
        if child is None:
            child = {}
            node[part] = child
        if not isinstance(child, dict):
            raise ValueError(f"unknown key {dotted}: {here} is not a section")
        node = child
    last = parts[-1]
    if isinstance(spec, Mapping) and last not in spec:
        raise ValueError(f"unknown key {dotted}; valid keys of {'.'.join(parts[:-1]) or 'the config'}: "
                         f"{sorted(spec)}")
    if isinstance(spec, Mapping) and isinstance(spec[last], Mapping):
        raise ValueError(f"{dotted} is a section; override one of its keys: {sorted(spec[last])}")
    node[last] = value


def _deep_merge(base: dict[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except OSError as e:
        raise ValueError(f"cannot read config {path}: {e}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"config {path} is not valid YAML: {e}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"config {path} must hold a mapping at the top level")
    return data


def load_config(
    algo: str, overrides: Mapping[str, Any] | list[str] | None = None, path: str | Path | None = None
) -> Config:
    """The validated config of ``algo``: packaged defaults <- ``path`` <- ``overrides``.

    ``path`` is an optional YAML file merged over the packaged defaults (e.g. a run folder's
    resolved config: ``run / exotherm.rundir.layout.CONFIG_FILE``, a name this layer leaves to
    the run-folder format), or a directory of configs holding ``<algo>.yaml``.  ``overrides``
    maps dotted keys to values (strings are parsed with YAML typing), or is a list of
    ``"dotted.key=value"`` strings.
    """
    registry.check_name(algo)
    data = _read_yaml(config_dir() / f"{algo}.yaml")
    if path is not None:
        p = Path(path)
        if p.is_dir():  # a configs directory
            p = p / f"{algo}.yaml"
        data = _deep_merge(data, _read_yaml(p))
    schema = _schema(algo)
    for dotted, value in parse_overrides(overrides).items():
        _apply_override(data, dotted, value, schema)
    return from_dict(algo, data)


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def to_dict(cfg: Config, complete: bool = False) -> dict[str, Any]:
    """The resolved config as plain data (the algorithm's keys only), loadable by :func:`load_config`.

    The keys added after the first release (:data:`EXTENSIONS`) and the optional sections are left out
    at their defaults (a config reads as it did before they existed) unless ``complete``: then every
    key is written, so that two runs' configs compare key by key (the report's variant labels)."""
    schema = _schema(cfg.algo)
    out: dict[str, Any] = {"algo": cfg.algo, "seed": cfg.seed}

    def section(obj: Any, spec: Mapping[str, Any], prefix: tuple[str, ...]) -> dict[str, Any]:
        d = {}
        for key, check in spec.items():
            v = getattr(obj, key)
            path = (*prefix, key)
            if not complete and path in EXTENSIONS and v == EXTENSIONS[path]:
                continue  # an addition at its default: the config reads as it did before the key existed
            d[key] = section(v, check, path) if isinstance(check, Mapping) else _plain(v)
        return d

    for name in _SECTION_TYPES:
        if name in _OPTIONAL_SECTIONS:  # left out at its defaults, written whole otherwise
            obj = getattr(cfg, name)
            if complete or obj != type(obj)():
                out[name] = {k: _plain(v) for k, v in dataclasses.asdict(obj).items()}
        elif name in schema:
            out[name] = section(getattr(cfg, name), schema[name], (name,))
    out["env_cfgs"] = {
        "task": {k: _plain(v) for k, v in dataclasses.asdict(cfg.env_cfgs.task).items()},
        "model": dataclasses.asdict(cfg.env_cfgs.model),
    }
    return out


def override_keys(algo: str) -> frozenset[str]:
    """Every dotted key that ``--set`` accepts for ``algo``: the keys of ``to_dict`` plus the additions.

    ``to_dict`` leaves out :data:`EXTENSIONS` at their defaults, so a list of keys taken from a
    default config's ``to_dict`` misses them; this one has them (``algo``, ``seed`` and
    ``train_cfgs.seeds`` included, as in ``to_dict``).
    """
    registry.check_name(algo)
    out: set[str] = set()

    def walk(spec: Mapping[str, Any], prefix: str) -> None:
        for key, check in spec.items():
            dotted = f"{prefix}{key}"
            if isinstance(check, Mapping):
                walk(check, dotted + ".")
            elif check == "env":
                for sub, cls in (("task", TaskConfig), ("model", CSTRParams)):
                    out.update(f"{dotted}.{sub}.{f.name}" for f in dataclasses.fields(cls))
            else:
                out.add(dotted)

    walk(_schema(algo), "")
    return frozenset(out)


def dump_yaml(cfg: Config) -> str:
    """``to_dict(cfg)`` as YAML text (key order as in the packaged files)."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=None)
