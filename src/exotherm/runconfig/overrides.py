"""The one ``--set`` grammar of every command: ``KEY=VALUE``, KEY a dotted path into the run config.

    parse_sets(["task.termination_penalty=100", "algo_cfgs.clip=0.2", "cost_limit=40"])
    -> {"env_cfgs.task.termination_penalty": 100, "algo_cfgs.clip": 0.2, "cost_limit": 40}

KEY is a section and key of the run config (:class:`~exotherm.runconfig.config.Config`:
OmniSafe's section names ``train_cfgs``, ``algo_cfgs``, ``model_cfgs``, ``lagrange_cfgs``,
``logger_cfgs``, and exotherm's ``shield_cfgs`` and ``env_cfgs``); ``task.FIELD`` and
``model.FIELD`` are short for ``env_cfgs.task.FIELD`` (:class:`~exotherm.task.config.TaskConfig`)
and ``env_cfgs.model.FIELD`` (:class:`~exotherm.model.params.CSTRParams`) and valid everywhere;
``cost_limit`` (:data:`COST_LIMIT_ALIAS`) is the one alias: the cost limit wherever the
algorithm keeps it.  VALUE is read as YAML (``0.2`` float, ``40`` int, ``true`` bool,
``[64, 64]`` list, ``null``), exponent-only floats such as ``6e6`` or ``1e-3`` as numbers too.
Errors are :class:`ValueError` naming the key as given and its valid choices.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from typing import Any

import yaml

from exotherm.runconfig.sections import ENV_SECTIONS

#: The alias of the cost limit: ``lagrange_cfgs.cost_limit`` or ``algo_cfgs.cost_limit``,
#: whichever the algorithm has (:func:`exotherm.runconfig.config.resolve_alias`).
COST_LIMIT_ALIAS = "cost_limit"
#: Short prefixes of the env sections, valid in every command.
SHORT_PREFIXES = {"task": "env_cfgs.task", "model": "env_cfgs.model"}

_NUM_RE = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def parse_value(text: str) -> Any:
    """A command-line value with YAML typing (plus ``6e6``-style floats, which YAML 1.1 reads as str)."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"cannot parse value {text!r}: {' '.join(str(e).split())}") from None
    if isinstance(value, str) and _NUM_RE.match(value.strip()):
        return float(value)
    return value


def expand(key: str) -> str:
    """The full dotted path of ``key`` (``task.X`` -> ``env_cfgs.task.X``); other keys unchanged."""
    head, dot, rest = key.partition(".")
    return f"{SHORT_PREFIXES[head]}.{rest}" if dot and head in SHORT_PREFIXES else key


def parse_sets(items: Mapping[str, Any] | Sequence[str] | None) -> dict[str, Any]:
    """``["a.b=1"]`` or ``{"a.b": "1"}`` to ``{"a.b": 1}``: keys expanded (:func:`expand`), values parsed.

    String values of a mapping are parsed as on the command line; other values are kept.
    """
    if not items:
        return {}
    if isinstance(items, Mapping):
        pairs = list(items.items())
    else:
        pairs = []
        for item in items:
            key, sep, value = str(item).partition("=")
            if not sep or not key.strip():
                raise ValueError(f"a setting must look like KEY=VALUE (KEY a dotted key such as task.dt or "
                                 f"algo_cfgs.clip, or cost_limit), got {item!r}")
            pairs.append((key, value))
    out: dict[str, Any] = {}
    for key, value in pairs:
        key = str(key).strip()
        if not all(key.split(".")):
            raise ValueError(f"malformed key {key!r}: give section.key, e.g. task.dt or algo_cfgs.clip")
        out[expand(key)] = parse_value(value) if isinstance(value, str) else value
    return out


def shown(key: str) -> str:
    """``key`` as a user writes it (``env_cfgs.task.X`` -> ``task.X``)."""
    for short, full in SHORT_PREFIXES.items():
        if key.startswith(full + "."):
            return f"{short}.{key[len(full) + 1:]}"
    return key


def check_env_key(key: str) -> tuple[str, str]:
    """(section, field) of an expanded env key ``env_cfgs.task.FIELD`` / ``env_cfgs.model.FIELD``.

    Raises ValueError naming the key and the valid ones where it is no field of the task or model.
    """
    parts = key.split(".")
    if len(parts) < 2 or parts[0] != "env_cfgs" or parts[1] not in ENV_SECTIONS:
        raise ValueError(f"unknown key {shown(key)}; give task.FIELD or model.FIELD "
                         f"(the sections of env_cfgs: {sorted(ENV_SECTIONS)})")
    names = sorted(f.name for f in dataclasses.fields(ENV_SECTIONS[parts[1]]))
    if len(parts) != 3 or parts[2] not in names:
        raise ValueError(f"unknown key {shown(key)}; valid keys of {parts[1]}: {names}")
    return parts[1], parts[2]


def env_sets(items: Mapping[str, Any] | Sequence[str] | None) -> dict[str, dict[str, Any]]:
    """The settings of a command without an algorithm (simulate, oracle): ``{"task": {...}, "model": {...}}``.

    Only ``task.FIELD`` / ``model.FIELD`` (or their full ``env_cfgs.`` paths) are keys here.
    """
    out: dict[str, dict[str, Any]] = {name: {} for name in ENV_SECTIONS}
    for key, value in parse_sets(items).items():
        section, name = check_env_key(key)
        out[section][name] = value
    return out


def env_error(exc: ValueError) -> ValueError:
    """A task's or model's own error (``TaskConfig.dt must ...``) in the grammar's names (``task.dt must ...``)."""
    msg = str(exc)
    for name, cls in ENV_SECTIONS.items():
        msg = msg.replace(f"{cls.__name__}.", f"{name}.")
    return ValueError(msg)


def env_configs(items: Mapping[str, Any] | Sequence[str] | None, task: Any = None,
                model: Any = None) -> tuple[Any, Any]:
    """(TaskConfig, CSTRParams): ``task``/``model`` (default: the paper's) with the settings ``items`` applied.

    Errors name the key as the grammar spells it (``task.dt must be > 0, got -1.0``).
    """
    sets = env_sets(items)
    base = {"task": task, "model": model}
    try:
        built = {name: (base[name] or cls()).replace(**sets[name]) for name, cls in ENV_SECTIONS.items()}
    except (TypeError, ValueError) as e:
        raise env_error(e) from None
    return built["task"], built["model"]
