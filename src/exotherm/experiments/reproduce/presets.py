"""The presets of ``exotherm reproduce``: what is trained, how it is evaluated and reported, as data.

:class:`Preset`, :data:`PRESETS` (``paper``, ``quick``), :func:`resolve_preset` (a preset with the
user's ``--set`` settings: preset fields by bare name, config keys in the one grammar of
:mod:`exotherm.runconfig.overrides`) and :func:`validate_preset`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from exotherm import schema
from exotherm.algos import registry
from exotherm.runconfig import COST_LIMIT_ALIAS, parse_sets

#: The DP oracle's resolution per preset level: (C_A points, T spacing [K], action levels, lambdas).
ORACLE_LEVELS: dict[str, tuple[int, float, int, tuple[float, ...]] | None] = {
    "full": (61, 0.5, 41, ()),  # () = exotherm.oracle.frontier.DEFAULT_LAMBDAS
    "coarse": (31, 1.0, 21, (0.0, 1.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 10000.0)),
    "none": None,
}


@dataclass(frozen=True)
class Preset:
    """One reproduction: what is trained, how it is evaluated and reported.

    ``set`` holds config overrides (dotted keys as ``exotherm train --set``, or the alias
    ``cost_limit``) applied to every algorithm that has the key; everything not given is
    the algorithm's Table 3 config (``exotherm/configs/<ALGO>.yaml``).
    """

    name: str
    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    total_steps: int  # environment steps per seed
    # environment steps per epoch; None: the configs' (Table 3: 5000); DAgger, APG: whole episodes (stages)
    steps_per_epoch: int | None = schema.key(schema.integer(1, optional=True), None)
    # checkpoint every N epochs; None: the configs' (100)
    save_model_freq: int | None = schema.key(schema.integer(1, optional=True), None)
    set: Mapping[str, Any] = field(default_factory=dict)
    episodes: int = schema.key(schema.integer(1), 100)  # evaluation episodes per seed (Section 2.6.6)
    eval_seed: int = schema.key(schema.integer(0), 1234)  # the common scenario set
    horizon: int = schema.key(schema.integer(1), 300)
    reps: int = schema.key(schema.integer(1), 2000)  # bootstrap replications of the report's CIs
    # --ray: seeds per Ray unit (None: all seeds of an algorithm)
    seeds_per_unit: int | None = schema.key(schema.integer(1, optional=True), None)
    num_cpus: float = schema.key(schema.POS, 1.0)  # --ray: CPUs per unit
    # the DP frontier of the runs' task: "full" (default grid, 25 lambdas), "coarse", "none"
    oracle: str = schema.key(schema.choice(tuple(ORACLE_LEVELS)), "full")
    budget: str = ""  # what the budget is and what it measured (shown in the command's output)


#: The presets.  ``paper``: the full protocol of Sections 2.6.5-2.6.6 (Table 3 configs).
#: ``quick``: the same pipeline on a budget that ends in about 15 minutes on this 2-core
#: machine with nothing else running -- the README's main job.
PRESETS: dict[str, Preset] = {
    "paper": Preset(
        name="paper", algorithms=registry.rl_names(), seeds=tuple(range(9)), total_steps=6_000_000,
        budget="the paper's protocol: 7 algorithms (the paper's five + CPO, CPPO-PID) x 9 seeds x 6e6 env steps, "
               "Table 3 configs (5000 steps per epoch), 100 evaluation episodes per seed; about 7 h of CPU time on "
               "this 2-core machine, extrapolated from the engine's 3-seed throughput (see the quick preset), "
               "not measured end to end"),
    # The budget of `quick` comes from the engine's throughput measured on this 2-core machine
    # (2026-12-13, Table 3 configs, 3 seeds vmapped, 5000 steps per epoch, the first 3-12 epochs):
    # CPU seconds per epoch PPO 1.05, PPOLag 1.46, PCPO 1.15, FOCOPS 1.2, P3O 0.35, CPO 0.72,
    # CPPOPID 1.16 -- about 7 s for one epoch of all seven -- plus about 15 s of compilation per
    # algorithm, under a minute of evaluation and half a minute of report.  80 epochs (4e5 steps
    # per seed) then take about 12-13 minutes; KL early stopping makes later epochs somewhat dearer.
    # Measured end to end (2026-12-13, commit fbebef0 + working tree): 14 min 13 s wall with a load
    # average of 9 from other jobs (train 815 s, evaluate 8.5 s, report 25.5 s), 10 min of CPU time
    # of the process -- about 10-12 minutes on this machine with nothing else running.
    # With the DP oracle stage (coarse grid, train + eval mode, 200 rollouts each) and the DP
    # policies evaluated (2026-12-15): 13 min 25 s wall (train 557 s, oracle 173 s, evaluate 33 s,
    # report 43 s), load average 1.5 at the start with a CI run of the test suite beside it.
    "quick": Preset(
        name="quick", algorithms=registry.rl_names(), seeds=(0, 1, 2), total_steps=400_000, steps_per_epoch=5000,
        save_model_freq=10, oracle="coarse",
        budget="7 algorithms x 3 seeds x 4e5 env steps (80 epochs of 5000 steps, Table 3 configs otherwise), "
               "100 evaluation episodes per seed, the DP frontier on a coarse grid in train and eval mode; "
               "measured 13 min 25 s on this 2-core machine with a CI run beside it (train 557 s, oracle 173 s, "
               "evaluate 33 s, report 43 s)"),
}

#: Preset fields ``--set FIELD=VALUE`` may override (``name`` and ``budget`` are descriptions).
PRESET_FIELDS = tuple(f.name for f in dataclasses.fields(Preset) if f.name not in ("name", "budget", "set"))
_ALIASES = {"algos": "algorithms"}
#: Preset fields declared with their check (:func:`exotherm.schema.key`).
CHECKED_FIELDS = tuple(f.name for f in dataclasses.fields(Preset) if "check" in f.metadata)


def _check_algorithms(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [a.strip() for a in value.split(",")]
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(a, str) and a for a in value):
        raise ValueError(f"{where}: give a comma-separated list of algorithms such as PPO,PPOLag, got {value!r}")
    for a in value:
        registry.check_name(a)
    if len(set(value)) != len(value):
        raise ValueError(f"{where}: an algorithm is repeated in {','.join(value)}")
    return tuple(value)


def resolve_preset(name: str, sets: Sequence[str] | Mapping[str, Any] = (), algos: str | Sequence[str] | None = None,
                   seeds: Any = None, total_steps: Any = None) -> Preset:
    """The preset ``name`` with the user's overrides, validated (ValueError naming the bad input)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    base = PRESETS[name]
    fields: dict[str, Any] = {}
    config_set: dict[str, Any] = dict(base.set)
    for key, value in parse_sets(sets).items():
        key = _ALIASES.get(key, key)
        if "." in key or key == COST_LIMIT_ALIAS:
            config_set[key] = value
        elif key in PRESET_FIELDS:
            fields[key] = value
        else:
            raise ValueError(f"set.{key}: not a preset field ({', '.join(PRESET_FIELDS)}) nor a dotted config key "
                       "such as algo_cfgs.update_iters or task.termination_penalty")
    if algos is not None:
        fields["algorithms"] = algos
    if seeds is not None:
        fields["seeds"] = seeds
    if total_steps is not None:
        fields["total_steps"] = total_steps

    p = dataclasses.asdict(base)
    p.update(fields)
    p["set"] = config_set
    resolved = validate_preset(p)
    changed = _overrides_of(base, resolved)
    if changed:  # the preset's budget text describes the preset, not this run
        resolved = dataclasses.replace(resolved, budget=f"{base.budget}; OVERRIDDEN here: {changed}")
    return resolved


def _overrides_of(base: Preset, new: Preset) -> str:
    """``"algorithms=PPO,PPOLag; total_steps=2000000"``: the fields of ``new`` that differ from ``base``."""
    parts = []
    for f in dataclasses.fields(Preset):
        if f.name in ("name", "budget"):
            continue
        old_v, new_v = getattr(base, f.name), getattr(new, f.name)
        if old_v == new_v:
            continue
        if f.name == "set":
            parts += [f"{k}={v}" for k, v in new_v.items() if old_v.get(k, object()) != v]
        elif isinstance(new_v, tuple):
            parts.append(f"{f.name}={','.join(map(str, new_v))}")
        else:
            parts.append(f"{f.name}={new_v}")
    return "; ".join(parts)


def validate_preset(p: Mapping[str, Any] | Preset) -> Preset:
    """A :class:`Preset` with every field checked (ValueError naming the bad one)."""
    from exotherm.experiments.train import parse_seeds, parse_steps

    p = dataclasses.asdict(p) if isinstance(p, Preset) else dict(p)
    config_set = dict(p.get("set") or {})
    p["algorithms"] = _check_algorithms(p["algorithms"], "algorithms")
    seeds_v = p["seeds"]
    if isinstance(seeds_v, (list, tuple)) and not seeds_v:
        raise ValueError("seeds: give at least one seed, e.g. 0-2")
    p["seeds"] = tuple(parse_seeds(list(seeds_v) if isinstance(seeds_v, tuple) else seeds_v))
    p["total_steps"] = parse_steps(p["total_steps"])
    p.update(schema.check_fields(Preset, {k: p[k] for k in CHECKED_FIELDS if k in p}, "", CHECKED_FIELDS))
    if p["steps_per_epoch"] is not None and p["total_steps"] < p["steps_per_epoch"]:
        raise ValueError(f"total_steps ({p['total_steps']}) is less than one epoch (steps_per_epoch "
                   f"{p['steps_per_epoch']}): nothing would be trained")
    for key in ("algo_cfgs.steps_per_epoch", "logger_cfgs.save_model_freq", "train_cfgs.total_steps",
                "train_cfgs.seeds", "seed", "algo"):
        if key in config_set:
            short = {"algo_cfgs.steps_per_epoch": "steps_per_epoch", "logger_cfgs.save_model_freq": "save_model_freq",
                     "train_cfgs.total_steps": "total_steps"}.get(key, "seeds" if "seed" in key else "algorithms")
            raise ValueError(f"set.{key}: give it as the preset field {short} ({short}=...)")
    if "algo_cfgs.oracle" in config_set:
        raise ValueError("set.algo_cfgs.oracle: reproduce gives DAgger its expert itself (the eval-mode DP oracle "
                         "it solves first, at the preset field oracle=coarse or oracle=full)")
    imitating = [a for a in p["algorithms"] if registry.spec(a).family == "imitation"]
    if imitating and ORACLE_LEVELS[p["oracle"]] is None:
        raise ValueError(f"{', '.join(imitating)} imitates the DP oracle that reproduce solves, and oracle=none "
                         "solves none: set oracle=coarse or oracle=full, or leave it out of the algorithms")
    p["set"] = config_set
    return Preset(**p)


def preset_dict(p: Preset) -> dict[str, Any]:
    """The preset as plain JSON-able data (as ``reproduce.json`` and ``--dry-run`` show it)."""
    d = dataclasses.asdict(p)
    d["algorithms"], d["seeds"], d["set"] = list(p.algorithms), list(p.seeds), dict(p.set)
    return d
