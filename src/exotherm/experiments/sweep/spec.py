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

from exotherm.algos import registry
from exotherm.model.params import CSTRParams
from exotherm.runconfig import COST_LIMIT_ALIAS, expand, override_keys, parse_value, resolve_alias
from exotherm.runconfig.overrides import check_env_key
from exotherm.rundir import layout
from exotherm.task.config import TaskConfig

SPEC_KEYS = ("name", "algorithms", "seeds", "seeds_per_unit", "total_steps", "set", "grid", "env", "evaluate",
             "num_cpus", "num_gpus", "max_retries", "storage", "compile_cache", "niceness")
STORAGE = ("auto", "shared", "gather")
EVAL_KEYS = ("episodes", "eval_seed", "horizon")
MANIFEST = layout.SWEEP_MANIFEST
RUNS_DIR = layout.RUNS_DIR
UNIT_FILE = layout.UNIT_FILE
UNITS_DIR = layout.UNITS_DIR
TOKEN_FILE = layout.SWEEP_TOKEN_FILE


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see the module docstring)."""

    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    seeds_per_unit: int
    total_steps: int | None = None
    set: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()  # (dotted key or alias, values); env axes included
    evaluate: Mapping[str, Any] | None = None
    num_cpus: float = 1.0
    num_gpus: float | str = "auto"
    max_retries: int = 3
    storage: str = "auto"
    compile_cache: bool = True
    niceness: int | None = None
    name: str = "sweep"
    raw: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def _err(msg: str) -> ValueError:
    return ValueError(f"sweep spec: {msg}")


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


def _num(value: Any, key: str, lo: float, integer: bool = False) -> Any:
    v = _parsed(value)
    if integer and isinstance(v, float) and v.is_integer():
        v = int(v)
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and (isinstance(v, int) or not integer)
    if not ok or v < lo:
        kind = "an integer" if integer else "a number"
        raise _err(f"{key} must be {kind} >= {lo}, got {value!r}")
    return v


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
    spu = _num(data.get("seeds_per_unit", len(seeds)), "seeds_per_unit", 1, integer=True)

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
        for k in ev:
            if k not in EVAL_KEYS:
                raise _err(f"unknown key evaluate.{k}; valid keys: {', '.join(EVAL_KEYS)}")
        evaluate = {k: _num(v, f"evaluate.{k}", 1 if k != "eval_seed" else 0, integer=True) for k, v in ev.items()}
    else:
        raise _err(f"evaluate must be true, false or a mapping of {', '.join(EVAL_KEYS)}, got {ev!r}")

    num_cpus = float(_num(data.get("num_cpus", 1), "num_cpus", 0))
    if num_cpus <= 0:
        raise _err(f"num_cpus must be a number > 0, got {data.get('num_cpus')!r}")
    num_gpus = data.get("num_gpus", "auto")
    if num_gpus != "auto":
        num_gpus = float(_num(num_gpus, "num_gpus", 0))
    max_retries = _num(data.get("max_retries", 3), "max_retries", 0, integer=True)
    storage = data.get("storage", "auto")
    if storage not in STORAGE:
        raise _err(f"storage must be one of {', '.join(STORAGE)}, got {storage!r}")
    compile_cache = data.get("compile_cache", True)
    if not isinstance(compile_cache, bool):
        raise _err(f"compile_cache must be true or false, got {compile_cache!r}")
    niceness = data.get("niceness")
    if niceness is not None and (isinstance(niceness, bool) or not isinstance(niceness, int)
                                 or not 0 <= niceness <= 19):
        raise _err(f"niceness must be an integer in 0..19 or null, got {niceness!r}")
    name = data.get("name", "sweep")
    if not isinstance(name, str) or not name:
        raise _err(f"name must be a non-empty string, got {name!r}")
    spec = SweepSpec(algorithms=algos, seeds=seeds, seeds_per_unit=int(spu), total_steps=total_steps,
                     set={k: {a: _parsed(x) for a, x in v.items()} if isinstance(v, Mapping) else _parsed(v)
                          for k, v in fixed.items()}, grid=tuple(axes), evaluate=evaluate,
                     num_cpus=num_cpus, num_gpus=num_gpus, max_retries=int(max_retries), storage=storage,
                     compile_cache=compile_cache, niceness=niceness, name=name, raw=data)
    return spec
