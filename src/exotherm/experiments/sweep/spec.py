"""The sweep spec: its keys and their checks (:func:`parse_spec`); the units it plans into are
:mod:`exotherm.experiments.sweep.unit`'s."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from exotherm import schema
from exotherm.algos import registry
from exotherm.model.params import CSTRParams
from exotherm.runconfig import COST_LIMIT_ALIAS, expand, override_keys, parse_value, resolve_alias
from exotherm.runconfig.overrides import check_env_key
from exotherm.rundir import layout
from exotherm.task.config import TaskConfig

SPEC_KEYS = ("name", "algorithms", "seeds", "seeds_per_unit", "total_steps", "set", "grid", "env", "evaluate",
             "num_cpus", "num_gpus", "max_retries", "storage", "compile_cache", "niceness")
STORAGE = ("auto", "shared", "gather")
MANIFEST = layout.SWEEP_MANIFEST
RUNS_DIR = layout.RUNS_DIR
UNIT_FILE = layout.UNIT_FILE
UNITS_DIR = layout.UNITS_DIR
TOKEN_FILE = layout.SWEEP_TOKEN_FILE


def _gpus(v: Any) -> Any:
    """``auto`` or a number of GPUs >= 0 per unit."""
    if v == "auto":
        return v
    try:
        return schema.NONNEG(v)
    except schema.Invalid:
        raise schema.Invalid("must be auto or a finite number >= 0") from None


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see the module docstring); each scalar key is declared with its check."""

    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    seeds_per_unit: int = schema.key(schema.integer(1))  # default: all seeds in one unit
    total_steps: int | None = None
    set: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()  # (dotted key or alias, values); env axes included
    evaluate: Mapping[str, Any] | None = None
    num_cpus: float = schema.key(schema.POS, 1.0)
    num_gpus: float | str = schema.key(_gpus, "auto")
    max_retries: int = schema.key(schema.integer(0), 3)
    storage: str = schema.key(schema.choice(STORAGE), "auto")
    compile_cache: bool = schema.key(schema.boolean, True)
    niceness: int | None = schema.key(schema.integer(0, 19, optional=True), None)
    name: str = schema.key(schema.text, "sweep")
    raw: Mapping[str, Any] = dataclasses.field(default_factory=dict)


SCALAR_KEYS = tuple(f.name for f in dataclasses.fields(SweepSpec) if "check" in f.metadata)
EVAL_CHECKS = {"episodes": schema.integer(1), "eval_seed": schema.integer(0), "horizon": schema.integer(1)}
EVAL_KEYS = tuple(EVAL_CHECKS)


def _err(msg: str) -> ValueError:
    return ValueError(f"sweep spec: {msg}")


def _checked(fn: Any, *args: Any) -> dict[str, Any]:
    """``fn(*args)`` (a check of :mod:`exotherm.schema`), its error prefixed as the spec's."""
    try:
        return fn(*args)
    except ValueError as e:
        raise _err(str(e)) from None


def read_spec_file(source: str | os.PathLike | Mapping[str, Any], what: str = "sweep spec") -> dict[str, Any]:
    """A YAML spec file (or a mapping, copied) as a dict; one-line ``ValueError`` naming ``what`` otherwise."""
    if isinstance(source, Mapping):
        return dict(source)

    path = Path(source)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ValueError(f"cannot read {what} {path}: {e}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{what} {path} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{what} {path} must hold a mapping at the top level")
    return data




_VALID_KEYS: dict[str, frozenset[str]] = {}


def valid_keys(algo: str) -> frozenset[str]:
    """Every dotted override key of ``algo``'s config (``algo_cfgs.clip``, ``env_cfgs.task.dt``, ...)."""
    if algo not in _VALID_KEYS:
        keys = set(override_keys(algo)) - {"algo", "seed", "train_cfgs.seeds"}
        _VALID_KEYS[algo] = frozenset(keys)
    return _VALID_KEYS[algo]


def resolve_key(key: str, algo: str) -> str | None:
    """The full dotted key ``key`` of the ``--set`` grammar (``task.dt``, ``algo_cfgs.clip``, ``cost_limit``)
    stands for in ``algo``'s config, or None where ``algo`` has no such key."""
    dotted = resolve_alias(algo, expand(key))
    return dotted if dotted in valid_keys(algo) else None


def _check_override_key(key: Any, algos: Sequence[str], where: str) -> None:
    if not isinstance(key, str) or not key:
        raise _err(f"{where}: keys must be dotted config keys such as algo_cfgs.clip, got {key!r}")
    if key in ("seed", "train_cfgs.seeds"):
        raise _err(f"{where}.{key}: seeds are given by the spec's 'seeds' key")
    if key == "algo":
        raise _err(f"{where}.{key}: algorithms are given by the spec's 'algorithms' key")
    if expand(key).startswith("env_cfgs."):
        try:
            check_env_key(expand(key))
        except ValueError as e:
            raise _err(f"{where}.{key}: {e}") from None
    if not any(resolve_key(key, a) is not None for a in algos):
        raise _err(f"{where}.{key} is not a config key of any algorithm of the sweep ({', '.join(algos)}); "
                   "keys look like algo_cfgs.clip, lagrange_cfgs.cost_limit, task.termination_penalty "
                   f"(or the alias {COST_LIMIT_ALIAS})")


def _env_key(field: Any) -> str:
    if not isinstance(field, str):
        raise _err(f"env: keys must be TaskConfig field names, got {field!r}")
    if field.startswith("model."):
        names = {f.name for f in dataclasses.fields(CSTRParams)}
        if field[6:] not in names:
            raise _err(f"env.{field} is not a CSTRParams field; valid: {sorted(names)}")
        return f"env_cfgs.model.{field[6:]}"
    names = {f.name for f in dataclasses.fields(TaskConfig)}
    if field not in names:
        raise _err(f"env.{field} is not a TaskConfig field; valid: {sorted(names)} (or model.<CSTRParams field>)")
    return f"env_cfgs.task.{field}"


def _typed_env_value(dotted: str, value: Any) -> Any:
    """An int given for a float field of TaskConfig/CSTRParams as float (so configs compare equal)."""
    cls = CSTRParams if dotted.startswith("env_cfgs.model.") else TaskConfig
    ann = {f.name: str(f.type) for f in dataclasses.fields(cls)}.get(dotted.rsplit(".", 1)[1], "")
    if ann == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _parsed(value: Any) -> Any:
    return parse_value(value) if isinstance(value, str) else value


def parse_spec(source: str | os.PathLike | Mapping[str, Any]) -> SweepSpec:
    """Read and check a sweep spec (a YAML file or a mapping); ValueError naming the bad key.

    The units' configs are resolved by :func:`exotherm.experiments.sweep.plan.load_spec`.
    """
    from exotherm.experiments.train import parse_seeds, parse_steps

    data = read_spec_file(source)
    for key in data:
        if key not in SPEC_KEYS:
            raise _err(f"unknown key {key!r}; valid keys: {', '.join(k for k in SPEC_KEYS if not k.startswith('_'))}")
    if "algorithms" not in data:
        raise _err("missing key 'algorithms' (a list such as [PPO, PPOLag])")
    algos = data["algorithms"]
    if isinstance(algos, str):
        algos = [algos]
    if not isinstance(algos, list) or not algos:
        raise _err(f"algorithms must be a non-empty list of algorithm names, got {data['algorithms']!r}")
    for a in algos:
        try:
            registry.check_name(a)
        except ValueError as e:
            raise _err(f"algorithms: {e}") from None
    if len(set(algos)) != len(algos):
        raise _err(f"algorithms: an algorithm is repeated in {algos}")
    algos = tuple(algos)

    if "seeds" not in data:
        raise _err("missing key 'seeds' (e.g. 0-8 or [0, 1, 2])")
    try:
        seeds = tuple(parse_seeds(data["seeds"]))
    except ValueError as e:
        raise _err(f"seeds: {e}") from None
    if not seeds:
        raise _err("seeds must not be empty")

    total_steps = None
    if data.get("total_steps") is not None:
        try:
            total_steps = parse_steps(data["total_steps"])
        except ValueError as e:
            raise _err(f"total_steps: {e}") from None

    fixed = data.get("set") or {}
    if not isinstance(fixed, Mapping):
        raise _err(f"set must be a mapping of dotted keys to values, got {fixed!r}")
    for key in fixed:
        value = fixed[key]
        if isinstance(value, Mapping):  # {ALGO: value}: a value per algorithm, for those it names
            if not value or any(a not in algos for a in value) or any(isinstance(v, Mapping) for v in value.values()):
                raise _err(f"set.{key} must be a value or a mapping of algorithms of the sweep ({', '.join(algos)}) "
                           f"to values, got {value!r}")
            _check_override_key(key, tuple(value), "set")
        else:
            _check_override_key(key, algos, "set")
    if total_steps is not None and "train_cfgs.total_steps" in fixed:
        raise _err("give total_steps or set.train_cfgs.total_steps, not both")

    axes: list[tuple[str, tuple[Any, ...]]] = []
    grid = data.get("grid") or {}
    if not isinstance(grid, Mapping):
        raise _err(f"grid must be a mapping of dotted keys to lists of values, got {grid!r}")
    for key, values in grid.items():
        _check_override_key(key, algos, "grid")
        if key in fixed:
            raise _err(f"grid.{key} is also fixed in set.{key}")
        if not isinstance(values, list):
            raise _err(f"grid.{key} must be a list of values, got {values!r}")
        if not values:
            raise _err(f"grid.{key} is an empty list: an empty grid has no units")
        axes.append((key, tuple(_parsed(v) for v in values)))
    env = data.get("env") or {}
    if not isinstance(env, Mapping):
        raise _err(f"env must be a mapping of TaskConfig fields to lists of values, got {env!r}")
    for field, values in env.items():
        dotted = _env_key(field)
        if dotted in grid or dotted in fixed:
            raise _err(f"env.{field} is also given as {dotted}")
        if not isinstance(values, list):
            raise _err(f"env.{field} must be a list of values, got {values!r}")
        if not values:
            raise _err(f"env.{field} is an empty list: an empty grid has no units")
        axes.append((dotted, tuple(_typed_env_value(dotted, _parsed(v)) for v in values)))
    for key, values in axes:
        if len({json.dumps(v, sort_keys=True, default=str) for v in values}) != len(values):
            raise _err(f"{key}: a value is repeated in {list(values)}")

    ev = data.get("evaluate", True)
    if ev is True:
        evaluate: dict[str, Any] | None = {}
    elif ev is False or ev is None:
        evaluate = None
    elif isinstance(ev, Mapping):
        unset = {("evaluate", k): None for k in EVAL_KEYS}  # a key left out: evaluate's own default
        checked = _checked(schema.check_section, {k: _parsed(v) for k, v in ev.items()}, EVAL_CHECKS, "evaluate", unset)
        evaluate = {k: v for k, v in checked.items() if k in ev}
    else:
        raise _err(f"evaluate must be true, false or a mapping of {', '.join(EVAL_KEYS)}, got {ev!r}")
    given = {k: _parsed(data[k]) if k in ("seeds_per_unit", "num_cpus", "num_gpus", "max_retries") else data[k]
             for k in SCALAR_KEYS if k in data}
    scalars = _checked(schema.check_fields, SweepSpec, {"seeds_per_unit": len(seeds), **given}, "", SCALAR_KEYS)
    return SweepSpec(algorithms=algos, seeds=seeds, total_steps=total_steps,
                     set={k: {a: _parsed(x) for a, x in v.items()} if isinstance(v, Mapping) else _parsed(v)
                          for k, v in fixed.items()}, grid=tuple(axes), evaluate=evaluate, raw=data, **scalars)
