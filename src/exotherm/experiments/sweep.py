"""Sweeps on Ray: algorithms x seeds x config overrides x env variants, fault-tolerant and resumable.

    exotherm sweep SPEC.yaml [--address ADDR] [--out DIR] [--num-cpus N]

    from exotherm.experiments.sweep import load_spec, plan_units, run_grid
    spec = load_spec("sweep.yaml")              # validated; ValueError naming the bad key
    units = plan_units(spec)                    # list[UnitSpec], deterministic
    result = run_grid(units, "runs/sweep")      # local Ray instance (or address="ray://..."/"auto")

A spec (YAML)::

    algorithms: [PPO, PPOLag]         # OmniSafe's spelling, as exotherm train --algo
    seeds: 0-8                        # "0-8", "0,3,5", a list or an int
    seeds_per_unit: 3                 # seeds vmapped in one training job (default: all of them)
    total_steps: 6e6                  # optional: train_cfgs.total_steps
    set:                              # fixed overrides (dotted keys as exotherm train --set)
      algo_cfgs.steps_per_epoch: 5000
    grid:                             # swept overrides: key -> non-empty list of values
      cost_limit: [40, 80, 120]       # alias of lagrange_cfgs.cost_limit / algo_cfgs.cost_limit
    env:                              # swept env variants: TaskConfig field (or model.<CSTRParams field>)
      termination_penalty: [0, 100]
    evaluate: true                    # or false, or {episodes: 100, eval_seed: 1234, horizon: 300}
    num_cpus: 1                       # CPUs per unit
    num_gpus: auto                    # per unit: auto = 1 where the cluster has GPUs, else 0
    max_retries: 3                    # retries of a unit whose worker dies
    storage: auto                     # auto | shared | gather (see below)
    compile_cache: true               # JAX's persistent compilation cache on each node
    niceness: null                    # the workers' nice level (null: Ray's default, 15)

The grid is the Cartesian product of ``grid`` and ``env`` for every algorithm.  A key
applies to the algorithms that have it (``lagrange_cfgs.cost_limit`` exists for PPOLag,
FOCOPS and CPPOPID, not for PPO); a key no algorithm of the sweep has is an error.
Grid points that resolve to the same config for an algorithm (PPO under every cost
limit) are one unit, not several.

**Unit of work**: one training job -- one algorithm and resolved config, a chunk of
``seeds_per_unit`` seeds vmapped (:func:`exotherm.experiments.train.train`) -- followed by
its evaluation (:func:`exotherm.experiments.evaluate.evaluate_runs`), as one Ray task
requesting ``num_cpus`` CPUs (and ``num_gpus`` GPUs only if the cluster reports GPUs).

**Layout** (deterministic, never a timestamp)::

    <out>/sweep.json                              the units of the sweeps run into <out>
    <out>/runs/<algo>-<hash>/unit.json            algorithm, overrides, grid labels, resolved config
    <out>/runs/<algo>-<hash>/<algo>/seed-<s>/     exotherm's run folder (run_dir.py), eval/ inside
    <out>/runs/<algo>-<hash>/units/seeds-<..>.json  one unit's record: host, attempts, wall time
    <out>/runs/PI-baseline-<hash>/eval/           the PI baseline on one env variant's scenarios
    <out>/variants/<grid point>/                  hard links: every algorithm at that grid point

``<hash>`` is :func:`config_hash`: SHA-256 of the resolved config dict (sorted keys,
numbers as floats) without the seeds, so each ``<algo>-<hash>`` folder is a valid
``exotherm train --out`` root.  ``exotherm report <out>/runs`` reads every run once (an
algorithm's grid points pooled); ``exotherm report <out>/variants/<grid point>``
compares the algorithms at one grid point (``cost_limit=40,termination_penalty=100.0``).
The variant folders exist when the grid has more than one point; do not report ``<out>``
itself then (it holds every run twice).

**Storage**: ``shared`` -- every worker writes under ``<out>`` (a shared filesystem such as
NFS, or the local disk of a one-machine instance).  ``gather`` -- a worker trains in a
node-local scratch folder and returns the unit's files as bytes; the driver writes them
under ``<out>``.  ``auto`` -- shared when the worker sees the token file the driver just
wrote into ``<out>``, else gather.

**Fault tolerance**: a unit whose worker dies is retried by Ray (``max_retries``) and
resumes from its last checkpoint (the engine checkpoints every
``logger_cfgs.save_model_freq`` epochs).  A sweep stopped and started again skips every
unit whose runs are finished (``done.json``) and evaluated with the same settings, and
resumes the others from their checkpoints.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exotherm.rundir import atomic, layout

SPEC_KEYS = ("name", "algorithms", "seeds", "seeds_per_unit", "total_steps", "set", "grid", "env", "evaluate",
             "num_cpus", "num_gpus", "max_retries", "storage", "compile_cache", "niceness",
             "_test_fault_kill_after_epochs")
STORAGE = ("auto", "shared", "gather")
EVAL_KEYS = ("episodes", "eval_seed", "horizon")
COST_LIMIT_ALIAS = "cost_limit"
MANIFEST = layout.SWEEP_MANIFEST
RUNS_DIR = layout.RUNS_DIR
UNIT_FILE = layout.UNIT_FILE
UNITS_DIR = layout.UNITS_DIR
TOKEN_FILE = layout.SWEEP_TOKEN_FILE
FAULT_MARKER = ".test-fault-injected"
SCRATCH_ENV = "EXOTHERM_SWEEP_SCRATCH"


# ----------------------------------------------------------------------------- spec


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
    test_fault_kill_after_epochs: int | None = None
    raw: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class UnitSpec:
    """One unit of work: one algorithm and config, a chunk of seeds, then its evaluation.

    ``overrides`` (dotted key -> value, ``train_cfgs.total_steps`` included) reproduce the
    config with :func:`exotherm.experiments.train.train`; ``labels`` are the grid values of
    this unit (for display and reports).  Picklable: it travels to the Ray workers.
    """

    algo: str
    seeds: tuple[int, ...]
    overrides: Mapping[str, Any]
    config_hash: str
    labels: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    epochs: int = 0
    evaluate: Mapping[str, Any] | None = None
    num_cpus: float = 1.0
    num_gpus: float | str = "auto"
    compile_cache: bool = True
    test_fault_kill_after_epochs: int | None = None
    variants: tuple[str, ...] = ()  # the grid points (variant_name) this config stands for
    env: Mapping[str, Any] | None = None  # {"task": TaskConfig fields, "model": CSTRParams fields}

    @property
    def name(self) -> str:
        """The unit's config folder: ``<algo>-<hash>``."""
        return f"{self.algo}-{self.config_hash}"

    @property
    def dirname(self) -> str:
        """The config folder relative to the output root: ``runs/<algo>-<hash>``."""
        return f"{RUNS_DIR}/{self.name}"

    @property
    def chunk(self) -> str:
        return "seeds-" + "_".join(str(s) for s in self.seeds)

    @property
    def uid(self) -> str:
        return f"{self.name}/{self.chunk}"

    def label(self) -> str:
        lab = " ".join(f"{k}={v}" for k, v in self.labels.items())
        return f"{self.uid}" + (f" [{lab}]" if lab else "")

    def run_dirs(self, root: str | os.PathLike) -> list[Path]:
        return [layout.run_path(Path(root) / self.dirname, self.algo, s) for s in self.seeds]

    def record_path(self, root: str | os.PathLike) -> Path:
        return Path(root) / self.dirname / UNITS_DIR / f"{self.chunk}.json"


def _err(msg: str) -> ValueError:
    return ValueError(f"sweep spec: {msg}")


def _read_spec(source: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(source, Mapping):
        return dict(source)
    import yaml

    path = Path(source)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ValueError(f"cannot read sweep spec {path}: {e}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"sweep spec {path} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"sweep spec {path} must hold a mapping at the top level")
    return data


def _flat_keys(d: Mapping[str, Any], prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out |= _flat_keys(v, key + ".")
        else:
            out.add(key)
    return out


_VALID_KEYS: dict[str, frozenset[str]] = {}


def valid_keys(algo: str) -> frozenset[str]:
    """Every dotted override key of ``algo``'s config (``algo_cfgs.clip``, ``env_cfgs.task.dt``, ...)."""
    if algo not in _VALID_KEYS:
        from exotherm.algos.config import load_config, to_dict

        keys = _flat_keys(to_dict(load_config(algo))) - {"algo", "seed", "train_cfgs.seeds"}
        _VALID_KEYS[algo] = frozenset(keys)
    return _VALID_KEYS[algo]


def resolve_key(key: str, algo: str) -> str | None:
    """The dotted key ``key`` stands for in ``algo``'s config, or None where ``algo`` has no such key."""
    keys = valid_keys(algo)
    if key == COST_LIMIT_ALIAS:
        for k in ("lagrange_cfgs.cost_limit", "algo_cfgs.cost_limit"):
            if k in keys:
                return k
        return None
    return key if key in keys else None


def _check_override_key(key: Any, algos: Sequence[str], where: str) -> None:
    if not isinstance(key, str) or not key:
        raise _err(f"{where}: keys must be dotted config keys such as algo_cfgs.clip, got {key!r}")
    if key in ("seed", "train_cfgs.seeds"):
        raise _err(f"{where}.{key}: seeds are given by the spec's 'seeds' key")
    if key == "algo":
        raise _err(f"{where}.{key}: algorithms are given by the spec's 'algorithms' key")
    if not any(resolve_key(key, a) is not None for a in algos):
        raise _err(f"{where}.{key} is not a config key of any algorithm of the sweep ({', '.join(algos)}); "
                   "keys look like algo_cfgs.clip, lagrange_cfgs.cost_limit, env_cfgs.task.termination_penalty "
                   f"(or the alias {COST_LIMIT_ALIAS})")


def _env_key(field: Any) -> str:
    from exotherm.model.params import CSTRParams
    from exotherm.task.config import TaskConfig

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
    from exotherm.model.params import CSTRParams
    from exotherm.task.config import TaskConfig

    cls = CSTRParams if dotted.startswith("env_cfgs.model.") else TaskConfig
    ann = {f.name: str(f.type) for f in dataclasses.fields(cls)}.get(dotted.rsplit(".", 1)[1], "")
    if ann == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _parsed(value: Any) -> Any:
    from exotherm.algos.config import parse_value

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


def load_spec(source: str | os.PathLike | Mapping[str, Any]) -> SweepSpec:
    """Read and validate a sweep spec (a YAML file or a mapping); ValueError naming the bad key."""
    from exotherm.algos import registry
    from exotherm.experiments.train import parse_seeds, parse_steps

    data = _read_spec(source)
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
    for a in algos:  # registered but not implemented yet -> a clear error now, not on a worker
        try:
            registry.get(a)
        except ValueError as e:
            raise _err(f"algorithms: {e}") from None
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
        _check_override_key(key, algos, "set")
        if isinstance(fixed[key], Mapping):
            raise _err(f"set.{key} must be a value, got a mapping")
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
    fault = data.get("_test_fault_kill_after_epochs")
    if fault is not None:
        fault = _num(fault, "_test_fault_kill_after_epochs", 1, integer=True)

    spec = SweepSpec(algorithms=algos, seeds=seeds, seeds_per_unit=int(spu), total_steps=total_steps,
                     set={k: _parsed(v) for k, v in fixed.items()}, grid=tuple(axes), evaluate=evaluate,
                     num_cpus=num_cpus, num_gpus=num_gpus, max_retries=int(max_retries), storage=storage,
                     compile_cache=compile_cache, niceness=niceness, name=name,
                     test_fault_kill_after_epochs=fault, raw=data)
    plan_units(spec)  # every unit's config resolves: bad values fail here, before anything starts
    return spec


# ----------------------------------------------------------------------------- units


def _canonical(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _canonical(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_canonical(x) for x in v]
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, (int, float)):
        return float(v)
    return str(v)


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def config_dict_without_seeds(cfg: Any) -> dict[str, Any]:
    """The resolved config as plain data, without ``seed`` and ``train_cfgs.seeds``."""
    from exotherm.algos.config import to_dict

    d = to_dict(cfg)
    d.pop("seed", None)
    d.get("train_cfgs", {}).pop("seeds", None)
    return d


def config_hash(cfg: Any, length: int = 12) -> str:
    """A stable hash of the resolved config: SHA-256 of its JSON (sorted keys, numbers as floats), seeds excluded."""
    text = json.dumps(_canonical(config_dict_without_seeds(cfg)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:length]


def _short_keys(keys: Sequence[str]) -> list[str]:
    short = [k.rsplit(".", 1)[-1] for k in keys]
    return short if len(set(short)) == len(short) else [k.removeprefix("env_cfgs.") for k in keys]


def variant_name(labels: Mapping[str, Any]) -> str:
    """A folder name for one grid point, e.g. ``cost_limit=40,termination_penalty=100.0`` (``all`` if none)."""
    if not labels:
        return "all"
    text = ",".join(f"{k}={v}" for k, v in labels.items())
    return "".join(c if c.isalnum() or c in "._=,+-" else "_" for c in text)


def plan_units(spec: SweepSpec) -> list[UnitSpec]:
    """Every unit of the grid, in a deterministic order (algorithm, grid point, seed chunk)."""
    from exotherm.experiments.train import resolve_config

    keys = [k for k, _ in spec.grid]
    short = _short_keys(keys)
    chunks = [spec.seeds[i:i + spec.seeds_per_unit] for i in range(0, len(spec.seeds), spec.seeds_per_unit)]
    configs: dict[str, dict[str, Any]] = {}  # hash -> what the units of that config share
    for algo in spec.algorithms:
        base = {}
        for key, value in spec.set.items():
            k = resolve_key(key, algo)
            if k is not None:
                base[k] = value
        if spec.total_steps is not None:
            base["train_cfgs.total_steps"] = spec.total_steps
        for point in itertools.product(*(values for _, values in spec.grid)):
            overrides = dict(base)
            labels = {}
            for key, name, value in zip(keys, short, point, strict=True):
                k = resolve_key(key, algo)
                if k is None:
                    continue
                overrides[k] = value
                labels[name] = value
            variant = variant_name(dict(zip(short, point, strict=True)))
            try:
                cfg = resolve_config(algo, list(spec.seeds), None, overrides)
            except ValueError as e:
                where = ", ".join(f"{k}={v!r}" for k, v in labels.items())
                raise _err(f"{algo}{' with ' + where if where else ''}: {e}") from None
            h = config_hash(cfg)
            if h in configs:  # e.g. PPO under every cost limit: one config, one unit, in every variant
                configs[h]["variants"].append(variant)
                continue
            env = {"task": _plain(dataclasses.asdict(cfg.env_cfgs.task)),
                   "model": _plain(dataclasses.asdict(cfg.env_cfgs.model))}
            configs[h] = {"algo": algo, "overrides": overrides, "labels": labels, "epochs": cfg.epochs,
                          "variants": [variant], "env": env}
    units = []
    for h, c in configs.items():
        for chunk in chunks:
            units.append(UnitSpec(algo=c["algo"], seeds=tuple(chunk), overrides=c["overrides"], config_hash=h,
                                  labels=c["labels"], epochs=c["epochs"], evaluate=spec.evaluate,
                                  num_cpus=spec.num_cpus, num_gpus=spec.num_gpus, compile_cache=spec.compile_cache,
                                  test_fault_kill_after_epochs=spec.test_fault_kill_after_epochs,
                                  variants=tuple(c["variants"]), env=c["env"]))
    return units


# ----------------------------------------------------------------------------- one unit (on a worker)


def _eval_kwargs(spec: UnitSpec) -> dict[str, Any]:
    from exotherm.evaluation import scenarios

    opts = dict(spec.evaluate or {})
    return {"episodes": int(opts.get("episodes", scenarios.DEFAULT_EPISODES)),
            "eval_seed": int(opts.get("eval_seed", scenarios.DEFAULT_EVAL_SEED)),
            "horizon": int(opts.get("horizon", scenarios.DEFAULT_HORIZON))}


def _evaluated(run: Path, kw: Mapping[str, Any]) -> bool:
    meta = layout.read_eval_meta(run)
    return meta is not None and all(meta.get(k) == kw[k] for k in ("eval_seed", "episodes", "horizon"))


def unit_finished(spec: UnitSpec, root: str | os.PathLike) -> bool:
    """Every run of the unit is trained (``done.json``) and, if asked, evaluated with the unit's settings."""
    runs = spec.run_dirs(root)
    if not all(layout.is_finished(r) for r in runs):
        return False
    if spec.evaluate is None:
        return True
    kw = _eval_kwargs(spec)
    return all(_evaluated(r, kw) for r in runs)


def _count_rows(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return max(sum(1 for _ in f) - 1, 0)
    except OSError:
        return 0


class _EpochWatcher(threading.Thread):
    """Reports the unit's epochs (rows of its progress.csv files) to the driver every few seconds."""

    def __init__(self, runs: list[Path], report: Callable[[dict], None], every_s: float = 2.0):
        super().__init__(daemon=True)
        self.runs, self.report, self.every_s = runs, report, every_s
        self.stop = threading.Event()

    def run(self) -> None:
        last = -1
        while not self.stop.wait(self.every_s):
            n = min(_count_rows(r / layout.PROGRESS_FILE) for r in self.runs)
            if n != last:
                last = n
                try:
                    self.report({"kind": "epoch", "epoch": n})
                except Exception:  # the driver may be gone; training goes on
                    return


def run_unit(spec: UnitSpec, out_root: str | os.PathLike,
             report: Callable[[dict], None] | None = None) -> Path:
    """Train (or resume) one unit under ``out_root`` and evaluate it; return ``<out_root>/runs/<algo>-<hash>``.

    Nothing finished is recomputed: :func:`~exotherm.experiments.train.train` skips finished
    seeds and resumes the others from their checkpoints; evaluation skips runs already
    evaluated with the same settings.  ``spec.test_fault_kill_after_epochs`` (tests only)
    makes the process ``os._exit(1)`` once after that many epochs of this call, as if its
    worker died; a marker file in the unit folder makes the retry proceed.
    """
    from exotherm.experiments.train import train

    root = Path(out_root)
    unit_root = root / spec.dirname
    record = spec.record_path(root)
    attempts_file = record.with_suffix(".attempts")
    attempts = _count_rows(attempts_file) + 1 if attempts_file.exists() else 1
    host = socket.gethostname()
    lines = attempts_file.read_text(encoding="utf-8") if attempts_file.exists() else "time,host,pid\n"
    atomic.atomic_write_text(attempts_file, lines + f"{time.time():.3f},{host},{os.getpid()}\n")
    if report is not None:
        report({"kind": "start", "host": host, "attempt": attempts})
    t0, cpu0 = time.time(), time.process_time()
    runs = spec.run_dirs(root)
    watcher = _EpochWatcher(runs, report) if report is not None else None
    if watcher is not None:
        watcher.start()
    try:
        marker = unit_root / UNITS_DIR / f"{spec.chunk}{FAULT_MARKER}"
        fault = spec.test_fault_kill_after_epochs
        if fault is not None and not marker.exists():
            train(spec.algo, seeds=list(spec.seeds), out=unit_root, overrides=dict(spec.overrides), progress=False,
                  stop_after_epochs=fault)
            if not all(layout.is_finished(r) for r in runs):
                atomic.atomic_write_text(marker, f"killed after {fault} epoch(s) at {time.time():.3f}\n")
                os._exit(1)  # a test fault: the worker dies mid-run
        train(spec.algo, seeds=list(spec.seeds), out=unit_root, overrides=dict(spec.overrides), progress=False)
        t_train = time.time() - t0
        evaluated = False
        if spec.evaluate is not None:
            from exotherm.experiments.evaluate import evaluate_runs

            evaluate_runs(runs, out=unit_root, baseline=False, progress=False, **_eval_kwargs(spec))
            evaluated = True
    finally:
        if watcher is not None:
            watcher.stop.set()
    final = {}
    for r in runs:
        try:
            final[r.name] = layout.read_done(r).get("final", {})
        except (OSError, json.JSONDecodeError):
            final[r.name] = {}
    atomic.atomic_write_json(record, {
        "unit": spec.uid, "algo": spec.algo, "seeds": list(spec.seeds), "config_hash": spec.config_hash,
        "labels": dict(spec.labels), "host": host, "pid": os.getpid(), "attempts": attempts,
        "train_wall_s": t_train, "wall_s": time.time() - t0, "cpu_s": time.process_time() - cpu0,
        "evaluated": evaluated,
        "evaluate": _eval_kwargs(spec) if evaluated else None, "final": final, "finished_at": time.time(),
    })
    return unit_root


# ----------------------------------------------------------------------------- the PI baseline


@dataclass(frozen=True)
class BaselineSpec:
    """The PI baseline on one env variant's evaluation scenarios (one per distinct env and eval settings)."""

    env: Mapping[str, Any]
    evaluate: Mapping[str, Any]
    env_hash: str
    variants: tuple[str, ...] = ()
    num_cpus: float = 1.0
    compile_cache: bool = True
    num_gpus: float = 0.0
    epochs: int = 0
    labels: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    algo = "PI"
    seeds: tuple[int, ...] = ()

    @property
    def name(self) -> str:
        return f"{layout.BASELINE_DIR}-{self.env_hash}"

    @property
    def dirname(self) -> str:
        return f"{RUNS_DIR}/{self.name}"

    @property
    def uid(self) -> str:
        return self.name

    def label(self) -> str:
        return f"{self.name} (PI baseline on {', '.join(self.variants) or 'the default env'})"


def baseline_jobs(units: Sequence[UnitSpec]) -> list[BaselineSpec]:
    """One PI-baseline evaluation per distinct (env, evaluation settings) of the evaluated units."""
    out: dict[str, dict[str, Any]] = {}
    for u in units:
        if u.evaluate is None or u.env is None:
            continue
        kw = _eval_kwargs(u)
        h = hashlib.sha256(json.dumps(_canonical({"env": u.env, "eval": kw}), sort_keys=True).encode()
                           ).hexdigest()[:12]
        entry = out.setdefault(h, {"env": u.env, "evaluate": kw, "variants": [], "num_cpus": u.num_cpus,
                                   "compile_cache": u.compile_cache})
        entry["variants"] += [v for v in u.variants if v not in entry["variants"]]
    return [BaselineSpec(env=e["env"], evaluate=e["evaluate"], env_hash=h, variants=tuple(e["variants"]),
                         num_cpus=e["num_cpus"], compile_cache=e["compile_cache"]) for h, e in out.items()]


def run_baseline(spec: BaselineSpec, out_root: str | os.PathLike) -> Path:
    """Evaluate the PI baseline as :func:`~exotherm.experiments.evaluate.evaluate_runs` does; return its folder."""
    from exotherm.experiments.evaluate import evaluate_baseline
    from exotherm.model.params import CSTRParams
    from exotherm.task.config import TaskConfig

    folder = Path(out_root) / spec.dirname
    kw = dict(spec.evaluate)
    evaluate_baseline(folder, CSTRParams(**spec.env["model"]), TaskConfig(**spec.env["task"]), kw["episodes"],
                      kw["eval_seed"], kw["horizon"], {"variants": list(spec.variants)})
    return folder


def job_finished(job: UnitSpec | BaselineSpec, root: str | os.PathLike) -> bool:
    if isinstance(job, BaselineSpec):
        return _evaluated(Path(root) / job.dirname, job.evaluate)
    return unit_finished(job, root)


# ----------------------------------------------------------------------------- per-variant views

VIEWS_DIR = layout.SWEEP_VIEWS_DIR


def _link(src: Path, dest: Path) -> None:
    """Hard-link ``src`` at ``dest`` (a copy across filesystems); nothing to do if it is the same file."""
    try:
        if dest.exists() and os.path.samefile(src, dest):
            return
    except OSError:
        pass
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.link")
    try:
        os.link(src, tmp)
    except OSError:
        import shutil

        shutil.copy2(src, tmp)
    os.replace(tmp, dest)


def write_views(units: Sequence[UnitSpec], baselines: Sequence[BaselineSpec],
                out_root: str | os.PathLike) -> list[Path]:
    """``<out>/variants/<grid point>/``: every algorithm's runs (and the PI baseline) at that grid point.

    ``exotherm report <out>/variants/<grid point>`` then compares the algorithms under one
    cost limit / env variant; ``exotherm report <out>`` would pool the variants of an
    algorithm.  Files are hard links (copies across filesystems), checkpoints left out.
    Written only when the grid has more than one point.
    """
    root = Path(out_root)
    variants = {v for u in units for v in u.variants}
    if len(variants) < 2:
        return []
    made = set()
    for u in units:
        for run in u.run_dirs(root):
            if not layout.is_finished(run):
                continue
            files = [p for p in run.rglob("*") if p.is_file() and layout.CHECKPOINT_DIR not in p.relative_to(run).parts
                     and not p.name.endswith(".tmp")]
            for v in u.variants:
                dest = root / VIEWS_DIR / v / u.algo / run.name
                for f in files:
                    _link(f, dest / f.relative_to(run))
                made.add(root / VIEWS_DIR / v)
    for b in baselines:
        src = root / b.dirname
        if not src.is_dir():
            continue
        for v in b.variants:
            for f in src.rglob("*"):
                if f.is_file() and not f.name.endswith(".tmp"):
                    _link(f, root / VIEWS_DIR / v / layout.BASELINE_DIR / f.relative_to(src))
            made.add(root / VIEWS_DIR / v)
    return sorted(made)


# ----------------------------------------------------------------------------- Ray task


def _unit_files(spec: UnitSpec, work_root: Path) -> dict[str, bytes]:
    """The unit's files under ``work_root`` (its run folders and records) as ``{relative path: bytes}``."""
    out: dict[str, bytes] = {}
    unit_root = work_root / spec.dirname
    bases = [*spec.run_dirs(work_root)]
    for base in bases:
        for p in sorted(base.rglob("*")):
            if p.is_file() and not p.name.endswith(".tmp"):
                out[p.relative_to(work_root).as_posix()] = p.read_bytes()
    units = unit_root / UNITS_DIR
    if units.is_dir():
        for p in sorted(units.glob(f"{spec.chunk}*")):
            if p.is_file():
                out[p.relative_to(work_root).as_posix()] = p.read_bytes()
    return out


def write_unit_files(files: Mapping[str, bytes], out_root: str | os.PathLike) -> int:
    """Write gathered files under ``out_root`` (atomically); refuse paths that leave it."""
    root = Path(out_root).resolve()
    for rel, data in files.items():
        dest = (root / rel).resolve()
        if root != dest and root not in dest.parents:
            raise ValueError(f"gathered file {rel!r} is outside the output root")
        atomic.atomic_write_bytes(dest, data)
    return len(files)


def _node_tmp() -> Path:
    return Path(os.environ.get(SCRATCH_ENV) or Path(tempfile.gettempdir()) / "exotherm-sweep")


def scratch_root(out_root: str | os.PathLike, driver_host: str) -> Path:
    """A node-local folder for a gathered sweep (stable across retries and restarts of the same sweep).

    Under ``$EXOTHERM_SWEEP_SCRATCH`` (default ``<tmp>/exotherm-sweep``); it is not removed
    after the files went back to the driver, so a node keeps its units' checkpoints.
    """
    key = hashlib.sha256(f"{driver_host}:{Path(out_root)}".encode()).hexdigest()[:16]
    return _node_tmp() / "work" / key


def _use_compile_cache() -> None:
    """JAX's persistent compilation cache on the node (``$JAX_COMPILATION_CACHE_DIR`` if set).

    Units of one config (seed chunks, retries, a resumed sweep) then compile once per node:
    a tiny unit's 30 s of compilation becomes ~5 s.  The cache only stores compiled code
    keyed by the program, so results are unchanged.
    """
    import jax

    path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(_node_tmp() / "jax-cache")
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", path)


def _unit_task(spec: UnitSpec, out_root: str, storage: str, token: str, driver_host: str,
               board: Any = None) -> dict[str, Any]:
    """The body of a unit's Ray task: decide the storage, run the unit, gather its files if needed."""
    shared = storage == "shared"
    if storage == "auto":
        try:
            shared = (Path(out_root) / TOKEN_FILE).read_text(encoding="utf-8").strip() == token
        except OSError:
            shared = False
    work = Path(out_root) if shared else scratch_root(out_root, driver_host)
    if spec.compile_cache:
        _use_compile_cache()

    def report(ev: dict) -> None:
        if board is not None:
            board.put.remote({"unit": spec.uid, **ev})

    if isinstance(spec, BaselineSpec):
        if report is not None:
            report({"kind": "start", "host": socket.gethostname(), "attempt": 1})
        folder = run_baseline(spec, work)
        files = None if shared else {p.relative_to(work).as_posix(): p.read_bytes()
                                     for p in sorted(folder.rglob("*")) if p.is_file()}
        return {"unit": spec.uid, "host": socket.gethostname(), "shared": shared, "files": files}
    run_unit(spec, work, report=report)
    files = None if shared else _unit_files(spec, work)
    return {"unit": spec.uid, "host": socket.gethostname(), "shared": shared, "files": files}


class _Board:
    """A Ray actor collecting the workers' progress events for the driver."""

    def __init__(self) -> None:
        self.events: list[dict] = []

    def put(self, ev: dict) -> None:
        self.events.append(ev)

    def take(self) -> list[dict]:
        ev, self.events = self.events, []
        return ev


# ----------------------------------------------------------------------------- the driver


@dataclass
class SweepResult:
    units: list[UnitSpec]
    out_root: Path
    skipped: list[str] = dataclasses.field(default_factory=list)  # finished before this call
    completed: list[str] = dataclasses.field(default_factory=list)  # run to the end in this call
    failed: dict[str, str] = dataclasses.field(default_factory=dict)  # unit -> error
    baselines: list[str] = dataclasses.field(default_factory=list)  # the PI-baseline jobs
    attempts: dict[str, int] = dataclasses.field(default_factory=dict)
    wall_s: float = 0.0
    workers: float = 0.0  # CPUs of the Ray cluster

    @property
    def submitted(self) -> int:
        return len(self.completed) + len(self.failed)

    def summary(self) -> str:
        lines = [f"sweep: {len(self.units)} unit(s) + {len(self.baselines)} PI baseline(s) under {self.out_root}: "
                 f"{len(self.completed)} run, "
                 f"{len(self.skipped)} skipped (finished before), {len(self.failed)} failed, "
                 f"in {self.wall_s:.1f} s"]
        for uid, err in self.failed.items():
            lines.append(f"  FAILED {uid}: {err}")
        return "\n".join(lines)


def _unit_entry(u: UnitSpec) -> dict[str, Any]:
    return {"unit": u.uid, "dir": u.dirname, "algo": u.algo, "seeds": list(u.seeds), "config_hash": u.config_hash,
            "labels": dict(u.labels), "overrides": dict(u.overrides)}


def write_manifest(units: Sequence[UnitSpec], out_root: Path, spec: SweepSpec | None = None) -> None:
    """``<out>/sweep.json`` (merged with the units of earlier sweeps into the same root) and each ``unit.json``."""
    from exotherm.experiments.train import resolve_config

    path = out_root / MANIFEST
    old: dict[str, Any] = {}
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            old = {}
    entries = {e["unit"]: e for e in old.get("units", []) if isinstance(e, dict) and "unit" in e}
    for u in units:
        entries[u.uid] = _unit_entry(u)
    sweeps = [s for s in old.get("sweeps", []) if isinstance(s, dict)]
    if spec is not None:
        sweeps = [s for s in sweeps if s.get("name") != spec.name] + [
            {"name": spec.name, "spec": json.loads(json.dumps(dict(spec.raw), default=str, sort_keys=True))}]
    _write_if_changed(path, {"sweeps": sweeps, "units": list(entries.values())})
    done = set()
    for u in units:
        if u.dirname in done:
            continue
        done.add(u.dirname)
        cfg = resolve_config(u.algo, list(u.seeds), None, dict(u.overrides))
        _write_if_changed(out_root / u.dirname / UNIT_FILE, {
            "algo": u.algo, "config_hash": u.config_hash, "labels": dict(u.labels),
            "overrides": dict(u.overrides), "config": config_dict_without_seeds(cfg)})


def _write_if_changed(path: Path, obj: Any) -> None:
    """Write JSON atomically unless the file already holds it (a rerun leaves every mtime alone)."""
    text = json.dumps(obj, indent=2, default=str) + "\n"
    try:
        if path.read_text(encoding="utf-8") == text:
            return
    except OSError:
        pass
    atomic.atomic_write_text(path, text)


def task_options(job: UnitSpec | BaselineSpec, cluster_gpus: float, max_retries: int,
                 niceness: int | None = None) -> dict[str, Any]:
    """The Ray options of a job: CPUs, GPUs (only where the cluster has GPUs), retries, its env.

    ``num_gpus: auto`` becomes 1 GPU on a cluster that reports GPUs and 0 elsewhere; the
    PI baseline never takes one.  Env vars go through the task's ``runtime_env`` (Ray merges
    them with the job's and keeps a separate worker process per env), so a CPU-only job on a
    GPU cluster gets ``JAX_PLATFORMS=cpu`` and a GPU unit ``XLA_PYTHON_CLIENT_PREALLOCATE=false``
    (units with a fractional ``num_gpus`` share a device).
    """
    gpus = 0.0
    if cluster_gpus > 0 and isinstance(job, UnitSpec):
        gpus = 1.0 if job.num_gpus == "auto" else float(job.num_gpus)
    env_vars = {}
    if niceness is not None:
        env_vars["RAY_worker_niceness"] = str(int(niceness))
    if cluster_gpus > 0 and gpus == 0:
        env_vars["JAX_PLATFORMS"] = "cpu"
    elif gpus > 0:
        env_vars["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    opts: dict[str, Any] = {"num_cpus": job.num_cpus, "num_gpus": gpus, "max_retries": int(max_retries),
                            "retry_exceptions": False, "name": job.uid}
    if env_vars:
        opts["runtime_env"] = {"env_vars": env_vars}
    return opts


def _connect(address: str | None, num_cpus: int | None, quiet: bool) -> bool:
    """Connect to Ray (a new local instance unless ``address``); True if this call started it."""
    import ray

    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": not quiet}
    if address:
        if num_cpus is not None:
            raise ValueError("--num-cpus sizes a local Ray instance; it cannot be given with --address")
        # Ray >= 2.5x clusters started with token authentication (the default of a local
        # `ray start` / ray.init) refuse a driver that does not send the token; a driver on
        # the same machine/user has it in ~/.ray/auth_token but only sends it in token mode.
        has_token = (Path.home() / ".ray" / "auth_token").exists() or bool(
            os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH"))
        if "RAY_AUTH_MODE" not in os.environ and has_token:
            os.environ["RAY_AUTH_MODE"] = "token"
            try:  # Ray reads its config when imported: refresh it (what Ray does for a new local cluster)
                from ray._raylet import Config

                Config.initialize("")
            except Exception:  # another Ray version: RAY_AUTH_MODE=token in the environment does it
                pass
        ray.init(address=address, **kw)
    else:
        ray.init(address="local", num_cpus=num_cpus, **kw)
    return True


def run_grid(units: Sequence[UnitSpec], out_root: str | os.PathLike, address: str | None = None,
             num_cpus: int | None = None, storage: str = "auto", max_retries: int = 3, progress: bool = True,
             spec: SweepSpec | None = None, echo: Callable[[str], None] | None = None,
             baseline: bool = True, niceness: int | None = None) -> SweepResult:
    """Run ``units`` as Ray tasks; results under ``out_root``.  Finished units are skipped.

    Connects to the Ray instance already initialised in this process, else to ``address``
    (``"auto"``, ``"ray://head:10001"``, ...), else starts a local one with ``num_cpus``
    CPUs (default: all).  A unit whose worker dies is retried ``max_retries`` times and
    resumes from its checkpoint; a unit that raises fails (its error is reported) and the
    others go on.  ``exotherm reproduce --ray`` calls this with its own units.

    With ``baseline``, the PI baseline is evaluated once per distinct env variant (and
    evaluation settings) of the evaluated units, as a job of its own
    (``<out>/PI-baseline-<hash>``).  At the end, when the grid has several points,
    ``<out>/variants/<point>/`` gathers each point's runs for ``exotherm report``.
    ``niceness`` sets the workers' nice level (Ray's default is 15: on a machine shared with
    other work, Ray's workers then only get the CPU time nobody else wants).
    """
    if storage not in STORAGE:
        raise ValueError(f"storage must be one of {', '.join(STORAGE)}, got {storage!r}")
    t_start = time.time()
    out_root = Path(out_root).expanduser().resolve()
    out_root.mkdir(parents=True, exist_ok=True)
    units = list(units)
    ids = [u.uid for u in units]
    if len(set(ids)) != len(ids):
        raise ValueError("run_grid: two units have the same config hash and seeds")
    result = SweepResult(units=units, out_root=out_root)
    write_manifest(units, out_root, spec)
    baselines = baseline_jobs(units) if baseline else []
    result.baselines = [b.uid for b in baselines]
    jobs: list[UnitSpec | BaselineSpec] = [*units, *baselines]

    from tqdm.auto import tqdm

    say = echo or (tqdm.write if progress else (lambda s: None))
    todo = []
    for u in jobs:
        if job_finished(u, out_root):
            result.skipped.append(u.uid)
        else:
            todo.append(u)
    if result.skipped:
        say(f"sweep: {len(result.skipped)} of {len(jobs)} job(s) finished before: skipped")
    if not todo:
        write_views(units, baselines, out_root)
        result.wall_s = time.time() - t_start
        return result

    import ray

    started = _connect(address, num_cpus, quiet=not progress)
    try:
        res = ray.cluster_resources()
        result.workers = float(res.get("CPU", 0))
        cluster_gpus = float(res.get("GPU", 0))
        token = uuid.uuid4().hex
        atomic.atomic_write_text(out_root / TOKEN_FILE, token + "\n")
        driver_host = socket.gethostname()
        board = _new_board(ray)
        task = ray.remote(_unit_task)
        say(f"sweep: {len(todo)} unit(s) to run on Ray ({result.workers:g} CPUs, {cluster_gpus:g} GPUs), "
            f"storage {storage}, out {out_root}")
        pending: dict[Any, UnitSpec | BaselineSpec] = {}
        for u in todo:
            if u.num_cpus > result.workers:
                raise ValueError(f"a unit requests {u.num_cpus:g} CPUs; the Ray cluster has {result.workers:g}")
            opts = task_options(u, cluster_gpus, max_retries, niceness)
            u_run = dataclasses.replace(u, num_gpus=opts["num_gpus"])
            ref = task.options(**opts).remote(u_run, str(out_root), storage, token, driver_host, board)
            pending[ref] = u
        by_id = {u.uid: u for u in todo}
        epochs: dict[str, int] = {}
        starts: dict[str, float] = {}
        shown = [""]
        bar = tqdm(total=len(jobs), initial=len(result.skipped), unit="unit", desc="sweep", dynamic_ncols=True,
                   disable=not progress)

        board_lost = [False]

        def show_events() -> None:
            if board_lost[0]:
                return
            try:
                events = ray.get(board.take.remote(), timeout=30)
            except ray.exceptions.RayError as e:  # its node died and it could not come back: progress only
                board_lost[0] = True
                say(f"  (progress events lost: {type(e).__name__}; the units go on, their results still come back)")
                return
            for ev in events:
                uid = ev.get("unit")
                if ev.get("kind") == "start":
                    attempt = int(ev.get("attempt", 1))
                    if uid in starts:  # a second start in this sweep: Ray retried the task
                        again = f" (attempt {attempt}: retried after its worker died, resuming from its checkpoint)"
                    elif attempt > 1:
                        again = f" (attempt {attempt}: resuming an earlier sweep's unit)"
                    else:
                        again = ""
                    starts[uid] = time.time()
                    result.attempts[uid] = attempt
                    say(f"  started  {by_id[uid].label()} on {ev.get('host')}{again}")
                elif ev.get("kind") == "epoch":
                    epochs[uid] = int(ev.get("epoch", 0))
            running = [f"{by_id[k].name}:{v}/{by_id[k].epochs}" for k, v in epochs.items() if k in by_id
                       and k not in result.completed and k not in result.failed]
            text = " ".join(running[:4]) + (" ..." if len(running) > 4 else "")
            if text != shown[0]:
                shown[0] = text
                bar.set_postfix_str(text, refresh=True)

        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                show_events()
                for ref in ready:
                    u = pending.pop(ref)
                    try:
                        out = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:
                        cause = e.cause if getattr(e, "cause", None) is not None else e
                        result.failed[u.uid] = f"{type(cause).__name__}: {cause}".splitlines()[0][:500]
                        say(f"  FAILED   {u.label()}: {result.failed[u.uid]}")
                    except ray.exceptions.RayError as e:  # the worker died more than max_retries times, ...
                        result.failed[u.uid] = f"{type(e).__name__}: {e}".splitlines()[0][:500]
                        say(f"  FAILED   {u.label()}: {result.failed[u.uid]}")
                    else:
                        if out.get("files") is not None:
                            write_unit_files(out["files"], out_root)
                        result.completed.append(u.uid)
                        dt = time.time() - starts.get(u.uid, t_start)
                        say(f"  finished {u.label()} in {dt:.1f} s on {out.get('host')}"
                            f"{'' if out.get('shared') else ' (gathered)'}{_final_text(u, out_root)}")
                    bar.update(1)
            show_events()
            views = write_views(units, baselines, out_root)
            if views:
                say(f"sweep: one folder per grid point for exotherm report: {out_root / VIEWS_DIR}/"
                    f"{{{','.join(v.name for v in views)}}}")
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            say("sweep interrupted: run the same command again to resume (finished units are skipped)")
            raise
        finally:
            bar.close()
    finally:
        if started:
            ray.shutdown()
    result.wall_s = time.time() - t_start
    return result


def _new_board(ray: Any) -> Any:
    """The progress board: on the driver's node (a worker node may die), restarted if its node dies."""
    opts: dict[str, Any] = {"num_cpus": 0, "max_restarts": -1, "max_task_retries": -1}
    try:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        opts["scheduling_strategy"] = NodeAffinitySchedulingStrategy(
            node_id=ray.get_runtime_context().get_node_id(), soft=True)
    except Exception:  # Ray Client or another Ray version: anywhere, restartable
        pass
    return ray.remote(**opts)(_Board).remote()


def _final_text(u: UnitSpec | BaselineSpec, root: Path) -> str:
    if isinstance(u, BaselineSpec):
        return ""
    try:
        rec = json.loads(u.record_path(root).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return ""
    vals = [v for v in rec.get("final", {}).values() if v]
    if not vals:
        return ""

    def mean(k: str) -> float:
        xs = [v[k] for v in vals if isinstance(v.get(k), (int, float))]
        return sum(xs) / len(xs) if xs else float("nan")

    return f": EpRet {mean('Metrics/EpRet'):.1f}, EpCost {mean('Metrics/EpCost'):.1f}"


def sweep(spec_source: str | os.PathLike | Mapping[str, Any], out: str | os.PathLike = "runs/sweep",
          address: str | None = None, num_cpus: int | None = None, progress: bool = True) -> SweepResult:
    """Validate the spec, plan the units and run them (``exotherm sweep``)."""
    spec = load_spec(spec_source)
    units = plan_units(spec)
    return run_grid(units, out, address=address, num_cpus=num_cpus, storage=spec.storage,
                    max_retries=spec.max_retries, progress=progress, spec=spec, niceness=spec.niceness)


def describe(units: Iterable[UnitSpec]) -> str:
    """One line per unit (for ``exotherm sweep --dry-run``)."""
    return "\n".join(f"{u.label()}  ({u.epochs} epochs, {u.num_cpus:g} CPU)" for u in units)
