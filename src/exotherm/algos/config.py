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
``cfg.cost_limit`` gives the cost limit wherever it lives.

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
standard deviations), ``penalty`` (0.0: cost charged per intervention).  Like the
extensions, :func:`to_dict` writes it only where it differs from the default.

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

from exotherm.model.params import CSTRParams
from exotherm.task.config import TaskConfig

ALGORITHMS = ("PPO", "PPOLag", "PCPO", "FOCOPS", "P3O", "CPO", "CPPOPID")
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

#: exotherm's additions to OmniSafe's keys (dotted path -> default): optional on load, and left
#: out of :func:`to_dict` while they hold the default (OmniSafe's behaviour).
EXTENSIONS: dict[tuple[str, ...], str] = {
    ("algo_cfgs", "reward_normalize_mode"): "omnisafe",
    ("algo_cfgs", "cost_normalize_mode"): "omnisafe",
    ("algo_cfgs", "line_search_mode"): "omnisafe",  # PCPO and CPO only
}


def config_dir() -> Path:
    """The directory of the packaged YAML files (``exotherm/configs``)."""
    return Path(__file__).resolve().parent.parent / "configs"


# ----------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class TrainCfgs:
    total_steps: int
    seeds: tuple[int, ...]  # exotherm: the protocol's seeds (Table 3: 9), vmapped in one job
    device: str = "cpu"
    vector_env_nums: int = 1


@dataclass(frozen=True)
class AlgoCfgs:
    # common to all on-policy algorithms of OmniSafe
    steps_per_epoch: int
    update_iters: int
    batch_size: int
    target_kl: float
    entropy_coef: float
    reward_normalize: bool
    cost_normalize: bool
    obs_normalize: bool
    kl_early_stop: bool
    use_max_grad_norm: bool
    max_grad_norm: float
    use_critic_norm: bool
    critic_norm_coef: float
    gamma: float
    cost_gamma: float
    lam: float
    lam_c: float
    adv_estimation_method: str
    standardized_rew_adv: bool
    standardized_cost_adv: bool
    penalty_coef: float
    use_cost: bool
    # algorithm-specific (None where the algorithm has no such key)
    clip: float | None = None  # PPO, PPOLag, FOCOPS, P3O, CPPOPID
    focops_eta: float | None = None  # FOCOPS
    focops_lam: float | None = None  # FOCOPS
    kappa: float | None = None  # P3O
    cost_limit: float | None = None  # PCPO, CPO, P3O
    cg_damping: float | None = None  # PCPO, CPO
    cg_iters: int | None = None  # PCPO, CPO
    fvp_obs: None = None  # PCPO, CPO (present in OmniSafe's YAML, unused by its code)
    fvp_sample_freq: int | None = None  # PCPO, CPO
    # exotherm's additions (EXTENSIONS): OmniSafe's behaviour by default
    reward_normalize_mode: str = "omnisafe"  # "omnisafe" (centre + scale) or "scale" (SB3 VecNormalize)
    cost_normalize_mode: str = "omnisafe"
    line_search_mode: str | None = None  # PCPO, CPO: "omnisafe" or "corrected"


@dataclass(frozen=True)
class NetCfgs:
    hidden_sizes: tuple[int, ...]
    activation: str
    lr: float | None


@dataclass(frozen=True)
class ModelCfgs:
    weight_initialization_mode: str
    actor_type: str
    linear_lr_decay: bool
    exploration_noise_anneal: bool
    std_range: tuple[float, float]
    actor: NetCfgs
    critic: NetCfgs


@dataclass(frozen=True)
class LagrangeCfgs:
    cost_limit: float
    lagrangian_multiplier_init: float
    # Lagrange (PPOLag, FOCOPS)
    lambda_lr: float | None = None
    lambda_optimizer: str | None = None
    lagrangian_upper_bound: float | None = None
    # PID Lagrangian (CPPOPID)
    pid_kp: float | None = None
    pid_ki: float | None = None
    pid_kd: float | None = None
    pid_d_delay: int | None = None
    pid_delta_p_ema_alpha: float | None = None
    pid_delta_d_ema_alpha: float | None = None
    sum_norm: bool | None = None
    diff_norm: bool | None = None
    penalty_max: float | None = None


@dataclass(frozen=True)
class LoggerCfgs:
    use_tensorboard: bool
    save_model_freq: int
    log_dir: str
    window_lens: int


@dataclass(frozen=True)
class ShieldCfgs:
    """The JAX shield in the training loop (exotherm's; off by default)."""

    enabled: bool = False
    margin: float = 1.0  # [K] worst-case margin to T_hard a shielded successor keeps
    noise_sigmas: float = 3.0  # the shield checks every measurement within this many noise sigmas of the one seen
    penalty: float = 0.0  # cost charged in every step the shield changes the action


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
        if self.lagrange_cfgs is not None:
            return self.lagrange_cfgs.cost_limit
        return self.algo_cfgs.cost_limit

    @property
    def epochs(self) -> int:
        """Number of epochs, ``total_steps // steps_per_epoch`` as OmniSafe computes it."""
        return self.train_cfgs.total_steps // self.algo_cfgs.steps_per_epoch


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

_COMMON_ALGO = {
    "steps_per_epoch": _int(1),
    "update_iters": _int(1),
    "batch_size": _int(1),
    "target_kl": _POS,
    "entropy_coef": _PROB,
    "reward_normalize": _bool,
    "cost_normalize": _bool,
    "obs_normalize": _bool,
    "kl_early_stop": _bool,
    "use_max_grad_norm": _bool,
    "max_grad_norm": _POS,
    "use_critic_norm": _bool,
    "critic_norm_coef": _NONNEG,
    "gamma": _PROB,
    "cost_gamma": _PROB,
    "lam": _PROB,
    "lam_c": _PROB,
    "adv_estimation_method": _choice(ADV_METHODS),
    "standardized_rew_adv": _bool,
    "standardized_cost_adv": _bool,
    "penalty_coef": _PROB,
    "use_cost": _bool,
    "reward_normalize_mode": _choice(NORMALIZE_MODES),
    "cost_normalize_mode": _choice(NORMALIZE_MODES),
}
_CLIP = {"clip": _NONNEG}
_SECOND_ORDER = {
    "cg_damping": _NONNEG,
    "cg_iters": _int(1),
    "fvp_obs": _null,
    "cost_limit": _NONNEG,
    "fvp_sample_freq": _int(1),
    "line_search_mode": _choice(LINE_SEARCH_MODES),
}
_LAGRANGE = {
    "cost_limit": _NONNEG,
    "lagrangian_multiplier_init": _NONNEG,
    "lambda_lr": _POS,
    "lambda_optimizer": _choice(LAMBDA_OPTIMIZERS),
}
_PID = {
    "pid_kp": _NONNEG,
    "pid_ki": _NONNEG,
    "pid_kd": _NONNEG,
    "pid_d_delay": _int(1),
    "pid_delta_p_ema_alpha": _float(0.0, 1.0, hi_open=True),
    "pid_delta_d_ema_alpha": _float(0.0, 1.0, hi_open=True),
    "sum_norm": _bool,
    "diff_norm": _bool,
    "cost_limit": _NONNEG,
    "penalty_max": _POS,
    "lagrangian_multiplier_init": _NONNEG,
}


def _net(actor_lr_optional: bool) -> dict[str, Callable[[Any], Any]]:
    return {
        "hidden_sizes": _int_list(1),
        "activation": _choice(ACTIVATIONS),
        "lr": _float(0.0, lo_open=True, optional=actor_lr_optional),
    }


def _model(actor_lr_optional: bool) -> dict[str, Any]:
    return {
        "weight_initialization_mode": _choice(INIT_MODES),
        "actor_type": _choice(ACTOR_TYPES),
        "linear_lr_decay": _bool,
        "exploration_noise_anneal": _bool,
        "std_range": _std_range,
        "actor": _net(actor_lr_optional),
        "critic": _net(False),
    }


_SHIELD = {
    "enabled": _bool,
    "margin": _NONNEG,
    "noise_sigmas": _NONNEG,
    "penalty": _NONNEG,
}
_SHIELD_DEFAULTS = dataclasses.asdict(ShieldCfgs())
_TRAIN = {
    "total_steps": _int(1),
    "seeds": _int_list(0, distinct=True),
    "device": _choice(DEVICES),
    "vector_env_nums": _int(1),
}
_LOGGER = {
    "use_tensorboard": _bool,
    "save_model_freq": _int(1),
    "log_dir": _str,
    "window_lens": _int(1),
}


def _schema(algo: str) -> dict[str, Any]:
    """The keys (with their checks) that ``algo`` has, section by section."""
    algo_cfgs = dict(_COMMON_ALGO)
    lagrange: dict[str, Any] | None = None
    second_order = algo in ("PCPO", "CPO")
    if algo in ("PPO", "PPOLag", "FOCOPS", "P3O", "CPPOPID"):
        algo_cfgs.update(_CLIP)
    if algo == "FOCOPS":
        algo_cfgs.update({"focops_eta": _POS, "focops_lam": _POS})
    if algo == "P3O":
        algo_cfgs.update({"kappa": _NONNEG, "cost_limit": _NONNEG})
    if second_order:
        algo_cfgs.update(_SECOND_ORDER)
    if algo in ("PPOLag", "FOCOPS"):
        lagrange = dict(_LAGRANGE)
        lagrange["lagrangian_upper_bound"] = _float(0.0, lo_open=True, optional=True)
    if algo == "CPPOPID":
        lagrange = dict(_PID)
    schema: dict[str, Any] = {
        "algo": _choice(ALGORITHMS),
        "seed": _int(0),
        "train_cfgs": _TRAIN,
        "algo_cfgs": algo_cfgs,
        "model_cfgs": _model(actor_lr_optional=second_order),
        "logger_cfgs": _LOGGER,
        "env_cfgs": "env",
        "shield_cfgs": _SHIELD,
    }
    if lagrange is not None:
        schema["lagrange_cfgs"] = lagrange
    return schema


#: Keys that may be left out of a YAML file, with the value they then take.
_OPTIONAL: dict[tuple[str, ...], Any] = {("lagrange_cfgs", "lagrangian_upper_bound"): None, ("env_cfgs",): {},
                                         **EXTENSIONS,
                                         **{("shield_cfgs", k): v for k, v in _SHIELD_DEFAULTS.items()}}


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
    if c.algo not in ("PCPO", "CPO") and c.model_cfgs.actor.lr is None:
        raise ValueError(f"model_cfgs.actor.lr must be a number > 0 for {c.algo}, got None")


def from_dict(algo: str, data: Mapping[str, Any]) -> Config:
    """Validate a complete config mapping (as read from YAML) for ``algo``."""
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {list(ALGORITHMS)}")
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
    for name in ("train_cfgs", "algo_cfgs", "model_cfgs", "logger_cfgs", "lagrange_cfgs"):
        if name not in schema:
            continue
        if name not in data:
            raise ValueError(f"missing key {name}")
        sections[name] = _check_section(data[name], schema[name], name)
    shield = data.get("shield_cfgs")
    sections["shield_cfgs"] = _check_section({} if shield is None else shield, _SHIELD, "shield_cfgs")
    m = sections["model_cfgs"]
    model = ModelCfgs(**{**m, "actor": NetCfgs(**m["actor"]), "critic": NetCfgs(**m["critic"])})
    cfg = Config(
        algo=flat["algo"],
        seed=flat["seed"],
        train_cfgs=TrainCfgs(**sections["train_cfgs"]),
        algo_cfgs=AlgoCfgs(**sections["algo_cfgs"]),
        model_cfgs=model,
        logger_cfgs=LoggerCfgs(**sections["logger_cfgs"]),
        lagrange_cfgs=LagrangeCfgs(**sections["lagrange_cfgs"]) if "lagrange_cfgs" in sections else None,
        env_cfgs=_env_cfgs(data.get("env_cfgs")),
        shield_cfgs=ShieldCfgs(**sections["shield_cfgs"]),
    )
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

    ``path`` is an optional YAML file (or a directory holding ``<algo>.yaml`` or ``config.yaml``)
    merged over the packaged defaults, e.g. a run folder's resolved
    ``config.yaml``.  ``overrides`` maps dotted keys to values (strings are
    parsed with YAML typing), or is a list of ``"dotted.key=value"`` strings.
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {list(ALGORITHMS)}")
    data = _read_yaml(config_dir() / f"{algo}.yaml")
    if path is not None:
        p = Path(path)
        if p.is_dir():  # a configs directory (<algo>.yaml) or a run folder (config.yaml)
            p = p / f"{algo}.yaml" if (p / f"{algo}.yaml").exists() else p / "config.yaml"
        data = _deep_merge(data, _read_yaml(p))
    schema = _schema(algo)
    for dotted, value in parse_overrides(overrides).items():
        _apply_override(data, dotted, value, schema)
    return from_dict(algo, data)


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


def to_dict(cfg: Config) -> dict[str, Any]:
    """The resolved config as plain data (the algorithm's keys only), loadable by :func:`load_config`."""
    schema = _schema(cfg.algo)
    out: dict[str, Any] = {"algo": cfg.algo, "seed": cfg.seed}

    def section(obj: Any, spec: Mapping[str, Any], prefix: tuple[str, ...]) -> dict[str, Any]:
        d = {}
        for key, check in spec.items():
            v = getattr(obj, key)
            path = (*prefix, key)
            if path in EXTENSIONS and v == EXTENSIONS[path]:
                continue  # an addition at its default: the config reads as it did before the key existed
            d[key] = section(v, check, path) if isinstance(check, Mapping) else _plain(v)
        return d

    for name in ("train_cfgs", "algo_cfgs", "model_cfgs", "lagrange_cfgs", "logger_cfgs"):
        if name in schema:
            out[name] = section(getattr(cfg, name), schema[name], (name,))
    out["env_cfgs"] = {
        "task": {k: _plain(v) for k, v in dataclasses.asdict(cfg.env_cfgs.task).items()},
        "model": dataclasses.asdict(cfg.env_cfgs.model),
    }
    shield = dataclasses.asdict(cfg.shield_cfgs)
    if shield != _SHIELD_DEFAULTS:  # off by default: a default config reads as before the section existed
        out["shield_cfgs"] = shield
    return out


def override_keys(algo: str) -> frozenset[str]:
    """Every dotted key that ``--set`` accepts for ``algo``: the keys of ``to_dict`` plus the additions.

    ``to_dict`` leaves out :data:`EXTENSIONS` at their defaults, so a list of keys taken from a
    default config's ``to_dict`` misses them; this one has them (``algo``, ``seed`` and
    ``train_cfgs.seeds`` included, as in ``to_dict``).
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {list(ALGORITHMS)}")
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
