"""The run config: one YAML per algorithm, loaded into a frozen, validated, hashable :class:`Config`.

    cfg = load_config("PPOLag", overrides=["algo_cfgs.clip=0.2", "task.observe_time=true"])
    cfg.algo_cfgs.clip, cfg.model_cfgs.actor.hidden_sizes, cfg.cost_limit, cfg.env_cfgs.task
    to_dict(cfg)            # the resolved config as plain YAML-able data

The YAML files (``exotherm/configs/<ALGO>.yaml``, shipped as package data; the repository's
``configs/`` points at the same directory) use OmniSafe 0.5.0's key names and section layout
(``train_cfgs``, ``algo_cfgs``, ``model_cfgs``, ``lagrange_cfgs``, ``logger_cfgs``), without
OmniSafe's ``defaults:`` wrapper, plus exotherm's ``env_cfgs`` (``task``: the
:class:`~exotherm.task.config.TaskConfig` fields, ``model``: the
:class:`~exotherm.model.params.CSTRParams` fields) and ``shield_cfgs``.  The algorithms' sections
are :mod:`exotherm.algos.config`'s, the others :mod:`exotherm.runconfig.sections`'; which keys an
algorithm has follows from its :class:`~exotherm.algos.registry.AlgoSpec`, and a key of another
algorithm is an unknown key (attributes of keys an algorithm lacks read ``None``).

Validation is done on load (:mod:`exotherm.schema`): an unknown key, a missing key, a wrong type
or an out-of-range value raises :class:`ValueError` naming the dotted key.  Overrides follow the
one ``--set`` grammar (:mod:`exotherm.runconfig.overrides`).  Keys exotherm added to OmniSafe's
(:data:`EXTENSIONS`) and the section ``shield_cfgs`` are optional and left out of :func:`to_dict`
at their defaults, so a default config resolves to the same text (and config hash) as before they
existed.  No JAX is imported here, so the CLI can load and validate quickly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from exotherm.algos import registry
from exotherm.algos.config import COST_LIMIT_KEYS, AlgoCfgs, LagrangeCfgs, ModelCfgs
from exotherm.runconfig.overrides import COST_LIMIT_ALIAS, parse_sets
from exotherm.runconfig.sections import ENV_SECTIONS, EnvCfgs, LoggerCfgs, ShieldCfgs, TrainCfgs
from exotherm.schema import build, check_section, choice, field_meta, integer, keys_of, number, plain

RL_ALGORITHMS = registry.rl_names()  # exotherm.algos.registry owns the list
SECTIONS = ("train_cfgs", "algo_cfgs", "model_cfgs", "lagrange_cfgs", "logger_cfgs", "env_cfgs", "shield_cfgs")

#: The OmniSafe release whose configs/on-policy/*.yaml the defaults come from.
OMNISAFE_VERSION = "0.5.0"
OMNISAFE_COMMIT = "acf201a3022b66e27d1ed6b9c3657190b84a1768"  # tag v0.5.0

_COST_LIMIT_PATHS = tuple(tuple(k.split(".")) for k in COST_LIMIT_KEYS)


def config_dir() -> Path:
    """The directory of the packaged YAML files (``exotherm/configs``)."""
    return Path(__file__).resolve().parent.parent / "configs"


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


# file order of the sections (to_dict writes them so)
_SECTION_TYPES: dict[str, type] = {"train_cfgs": TrainCfgs, "algo_cfgs": AlgoCfgs, "model_cfgs": ModelCfgs,
                                   "lagrange_cfgs": LagrangeCfgs, "logger_cfgs": LoggerCfgs,
                                   "shield_cfgs": ShieldCfgs}
#: Sections a file may leave out (every key an extension): read as their defaults.
_OPTIONAL_SECTIONS = ("shield_cfgs",)

_META = {path: m for name, cls in _SECTION_TYPES.items() for path, m in field_meta(cls, (name,)).items()}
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
    schema: dict[str, Any] = {"algo": choice(registry.all_names()), "seed": integer(0)}
    for name, cls in _SECTION_TYPES.items():
        if name != "lagrange_cfgs" or spec.lagrange is not None:
            schema[name] = keys_of(cls, groups)
    if spec.second_order:  # no actor optimiser (OmniSafe's CPO/PCPO YAML: actor lr null)
        schema["model_cfgs"]["actor"]["lr"] = number(0.0, lo_open=True, optional=True)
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


def _env_cfgs(data: Any) -> EnvCfgs:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ValueError(f"env_cfgs must be a mapping, got {data!r}")
    for key in data:
        if key not in ENV_SECTIONS:
            raise ValueError(f"unknown key env_cfgs.{key}; valid keys of env_cfgs: {sorted(ENV_SECTIONS)}")
    built = {}
    for key, cls in ENV_SECTIONS.items():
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
    flat = check_section({"algo": algo, "seed": data.get("seed", 0)}, top, "", _OPTIONAL)
    sections = {}
    for name in ("train_cfgs", "algo_cfgs", "model_cfgs", "logger_cfgs", "lagrange_cfgs", *_OPTIONAL_SECTIONS):
        if name not in schema:
            continue
        if name not in data and name not in _OPTIONAL_SECTIONS:
            raise ValueError(f"missing key {name}")
        given = data.get(name)
        sections[name] = check_section({} if given is None else given, schema[name], name, _OPTIONAL)
    cfg = Config(algo=flat["algo"], seed=flat["seed"], env_cfgs=_env_cfgs(data.get("env_cfgs")),
                 **{name: build(_SECTION_TYPES[name], checked) for name, checked in sections.items()})
    _cross_checks(cfg)
    return cfg


def _apply_override(data: dict[str, Any], dotted: str, value: Any, schema: Mapping[str, Any]) -> None:
    parts = dotted.split(".")
    node: Any = data
    spec: Any = schema
    for i, part in enumerate(parts[:-1]):
        here = ".".join(parts[: i + 1])
        if spec == "env":  # env_cfgs.task.<field> / env_cfgs.model.<field>
            spec = None
            if part not in ENV_SECTIONS:
                raise ValueError(f"unknown key {dotted}; valid sections of env_cfgs: {sorted(ENV_SECTIONS)}"
                                 f" (short: {', '.join(f'{s}.FIELD' for s in ENV_SECTIONS)})")
            names = sorted(f.name for f in dataclasses.fields(ENV_SECTIONS[part]))
            if len(parts) != i + 2 or parts[-1] not in names:
                raise ValueError(f"unknown key {dotted}; valid keys of {part}: {names}")
        elif spec is not None:
            if not isinstance(spec, Mapping) or part not in spec or not isinstance(spec[part], (Mapping, str)):
                valid = sorted(k for k, v in spec.items() if isinstance(v, (Mapping, str))) if isinstance(
                    spec, Mapping) else []
                raise ValueError(f"unknown key {dotted}: {here} is not a section; valid sections"
                                 f"{' of ' + '.'.join(parts[:i]) if i else ''}: {valid}"
                                 + (" (or task.FIELD, model.FIELD, cost_limit)" if not i else ""))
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
    if isinstance(spec, Mapping) and isinstance(spec[last], (Mapping, str)):
        sub = sorted(spec[last]) if isinstance(spec[last], Mapping) else ["task.FIELD", "model.FIELD"]
        raise ValueError(f"{dotted} is a section; set one of its keys: {sub}")
    node[last] = value


def apply_sets(algo: str, data: dict[str, Any], overrides: Mapping[str, Any] | Sequence[str] | None) -> None:
    """Apply ``--set`` overrides (the one grammar, the alias ``cost_limit`` resolved) to config mapping ``data``."""
    schema = _schema(algo)
    for dotted, value in parse_sets(overrides).items():
        if dotted == COST_LIMIT_ALIAS:
            key = cost_limit_key(algo)
            if key is None:
                raise ValueError(f"{COST_LIMIT_ALIAS}: {algo} has no cost limit (it is unconstrained)")
            dotted = key
        _apply_override(data, dotted, value, schema)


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
    algo: str, overrides: Mapping[str, Any] | Sequence[str] | None = None, path: str | Path | None = None
) -> Config:
    """The validated config of ``algo``: packaged defaults <- ``path`` <- ``overrides``.

    ``path`` is an optional YAML file merged over the packaged defaults (e.g. a run folder's
    resolved config: ``run / exotherm.rundir.layout.CONFIG_FILE``), or a directory of configs
    holding ``<algo>.yaml``.  ``overrides`` maps keys of the ``--set`` grammar
    (:mod:`exotherm.runconfig.overrides`) to values (strings parsed with YAML typing), or is a
    list of ``"KEY=VALUE"`` strings.
    """
    registry.check_name(algo)
    data = _read_yaml(config_dir() / f"{algo}.yaml")
    if path is not None:
        p = Path(path)
        if p.is_dir():  # a configs directory
            p = p / f"{algo}.yaml"
        data = _deep_merge(data, _read_yaml(p))
    apply_sets(algo, data, overrides)
    return from_dict(algo, data)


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
            d[key] = section(v, check, path) if isinstance(check, Mapping) else plain(v)
        return d

    for name in _SECTION_TYPES:
        if name in _OPTIONAL_SECTIONS:  # left out at its defaults, written whole otherwise
            obj = getattr(cfg, name)
            if complete or obj != type(obj)():
                out[name] = {k: plain(v) for k, v in dataclasses.asdict(obj).items()}
        elif name in schema:
            out[name] = section(getattr(cfg, name), schema[name], (name,))
    out["env_cfgs"] = {
        "task": {k: plain(v) for k, v in dataclasses.asdict(cfg.env_cfgs.task).items()},
        "model": dataclasses.asdict(cfg.env_cfgs.model),
    }
    return out


def override_keys(algo: str) -> frozenset[str]:
    """Every full dotted key that ``--set`` accepts for ``algo``: the keys of ``to_dict`` plus the additions.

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
                for sub, cls in ENV_SECTIONS.items():
                    out.update(f"{dotted}.{sub}.{f.name}" for f in dataclasses.fields(cls))
            else:
                out.add(dotted)

    walk(_schema(algo), "")
    return frozenset(out)


def dump_yaml(cfg: Config) -> str:
    """``to_dict(cfg)`` as YAML text (key order as in the packaged files)."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=None)
