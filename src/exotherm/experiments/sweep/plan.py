"""Planning a sweep: config hashes, one :class:`~exotherm.experiments.sweep.spec.UnitSpec` per algorithm x grid
point x seed chunk (deduplicated), the PI-baseline jobs, and the manifest ``sweep.json``."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from exotherm.experiments.sweep.spec import MANIFEST, UNIT_FILE, SweepSpec, parse_spec, resolve_key
from exotherm.experiments.sweep.unit import BaselineSpec, UnitSpec, eval_kwargs
from exotherm.runconfig import to_dict
from exotherm.rundir import atomic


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
            if isinstance(value, Mapping):  # a value per algorithm
                if algo not in value:
                    continue
                value = value[algo]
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
                raise ValueError(f"sweep spec: {algo}{' with ' + where if where else ''}: {e}") from None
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
                                  variants=tuple(c["variants"]), env=c["env"]))
    return units


def baseline_jobs(units: Sequence[UnitSpec]) -> list[BaselineSpec]:
    """One PI-baseline evaluation per distinct (env, evaluation settings) of the evaluated units."""
    out: dict[str, dict[str, Any]] = {}
    for u in units:
        if u.evaluate is None or u.env is None:
            continue
        kw = eval_kwargs(u)
        h = hashlib.sha256(json.dumps(_canonical({"env": u.env, "eval": kw}), sort_keys=True).encode()
                           ).hexdigest()[:12]
        entry = out.setdefault(h, {"env": u.env, "evaluate": kw, "variants": [], "num_cpus": u.num_cpus,
                                   "compile_cache": u.compile_cache})
        entry["variants"] += [v for v in u.variants if v not in entry["variants"]]
    return [BaselineSpec(env=e["env"], evaluate=e["evaluate"], env_hash=h, variants=tuple(e["variants"]),
                         num_cpus=e["num_cpus"], compile_cache=e["compile_cache"]) for h, e in out.items()]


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


def describe(units: Iterable[UnitSpec]) -> str:
    """One line per unit (for ``exotherm sweep --dry-run``)."""
    return "\n".join(f"{u.label()}  ({u.epochs} epochs, {u.num_cpus:g} CPU)" for u in units)


def load_spec(source: str | os.PathLike | Mapping[str, Any]) -> SweepSpec:
    """Read and validate a sweep spec (a YAML file or a mapping): its keys, then every unit's config.

    ValueError naming the bad key; bad values fail here, before anything starts.
    """
    spec = parse_spec(source)
    plan_units(spec)
    return spec
