"""A study: every training run and evaluation result found below one folder.

Training runs are folders with ``progress.csv`` (OmniSafe's column names), their
``config.yaml`` and ``meta.json``; evaluation results are ``<folder>/eval/`` as written
by ``exotherm evaluate`` (:mod:`exotherm.evaluation.store`; training runs and the PI baseline).
File names: :mod:`exotherm.rundir.layout`.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from exotherm import runconfig
from exotherm.algos import registry
from exotherm.evaluation.controllers import BASELINE_ALGO, FILTER_SUFFIX, SHIELD_SUFFIX
from exotherm.reports.labels import describe
from exotherm.runconfig import DEFAULT_COST_LIMIT
from exotherm.rundir import layout

#: The paper's algorithms first (Table 4 order), then the extra ones, then the baseline.
ORDER = (*registry.table_order(), BASELINE_ALGO)
DISPLAY = {**{s.name: s.display for s in registry.SPECS}, BASELINE_ALGO: "PI (baseline)",
           "DP-reward": "DP max E[R] (true state)", "DP-cost": "DP min E[C] (true state)",
           "DP-reward-obs": "DP max E[R] (noisy obs.)", "NMPC": "NMPC (noisy obs.)",
           "NMPC-oracle": "NMPC (true state, knows the jump)"}

EP_RET, EP_COST, EP_LEN, STEPS = "Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "TotalEnvSteps"


def base_algo(label: str) -> str:
    """``"PPOLag [cost_limit=40.0]"`` -> ``"PPOLag"`` (the algorithm of a variant label)."""
    return label.split(" [", 1)[0]


#: Row-name suffixes of a controller behind a safety layer (``exotherm evaluate --filter`` / ``--shield``)
#: and how a report writes them.
SUFFIXES = {FILTER_SUFFIX: " + filter", SHIELD_SUFFIX: " + shield"}


def unfiltered(algo: str) -> str:
    """``"PPO+filter"`` / ``"PPO+shield"`` -> ``"PPO"`` (the controller behind the safety layer; others unchanged)."""
    for suffix in SUFFIXES:
        if algo.endswith(suffix):
            return algo.removesuffix(suffix)
    return algo


def display_name(algo: str) -> str:
    base = base_algo(algo)
    core = unfiltered(base)
    return DISPLAY.get(core, core) + SUFFIXES.get(base[len(core):], "") + describe(algo[len(base):])


def sort_algos(algos) -> list[str]:
    """The paper's order; a controller behind the filter right after the same controller without it."""
    algos = list(dict.fromkeys(algos))

    def key(a: str) -> tuple:
        core = unfiltered(base_algo(a))
        return (ORDER.index(core) if core in ORDER else len(ORDER) - 0.5, core, core != base_algo(a), a)

    return sorted(algos, key=key)


@dataclass
class TrainRun:
    path: Path
    algo: str
    seed: int
    progress: pd.DataFrame
    config: dict
    meta: dict
    cost_limit: float | None

    @property
    def finished(self) -> bool | None:
        """done.json exists: True; an engine run (meta.json) without it: False; otherwise unknown (None)."""
        if layout.is_finished(self.path):
            return True
        return False if self.meta else None


@dataclass
class EvalRun:
    path: Path
    algo: str
    seed: int
    meta: dict
    baseline: bool

    @property
    def training_finished(self) -> bool | None:
        """Whether the evaluated run had finished training (recorded by evaluate; None: unknown)."""
        return self.meta.get("training_finished")

    def trajectories(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / layout.EVAL_DIR / layout.TRAJECTORIES_FILE)


@dataclass
class Study:
    root: Path
    train: list[TrainRun] = field(default_factory=list)
    evals: list[EvalRun] = field(default_factory=list)
    episodes: pd.DataFrame = field(default_factory=pd.DataFrame)

    @property
    def algos(self) -> list[str]:
        return sort_algos([r.algo for r in self.train] + self.eval_algos)

    @property
    def train_algos(self) -> list[str]:
        return sort_algos(r.algo for r in self.train)

    @property
    def eval_algos(self) -> list[str]:
        found = [e.algo for e in self.evals]
        if not self.episodes.empty:
            found += self.episodes["algo"].unique().tolist()
        return sort_algos(found)

    @property
    def cost_limit(self) -> float:
        """The runs' cost limit d (the most common one; 80 if no run states one)."""
        limits = [r.cost_limit for r in self.train if r.cost_limit is not None]
        return max(set(limits), key=limits.count) if limits else DEFAULT_COST_LIMIT

    def runs_of(self, algo: str) -> list[TrainRun]:
        return sorted((r for r in self.train if r.algo == algo), key=lambda r: r.seed)

    def evals_of(self, algo: str) -> list[EvalRun]:
        return sorted((e for e in self.evals if e.algo == algo), key=lambda e: e.seed)

    def is_baseline(self, algo: str) -> bool:
        return any(e.baseline for e in self.evals_of(algo))


#: config keys that differ between the seeds of one configuration (ignored when telling variants apart)
_SEED_KEYS = ("seed", "train_cfgs.seeds", "logger_cfgs.")


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix[:-1]: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flatten(v, f"{prefix}{k}."))
    return out


def variant_labels(configs: dict[Any, dict]) -> dict[Any, str]:
    """For the runs of one algorithm, ``" [key=value, ...]"`` naming the config keys that differ
    between them (``""`` for all when they share one configuration, seeds aside)."""
    flat = {i: {k: v for k, v in _flatten(c).items() if not k.startswith(_SEED_KEYS)} for i, c in configs.items()}
    keys = sorted({k for f in flat.values() for k in f})
    varying = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True, default=str) for f in flat.values()}) > 1]
    if not varying:
        return {i: "" for i in configs}
    return {i: " [" + ", ".join(f"{k.rsplit('.', 1)[-1]}={f.get(k)}" for k in varying) + "]"
            for i, f in flat.items()}


def _file_id(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_dev, st.st_ino


#: What tells two baseline evaluations apart; equal in all of them, they are the same episodes.
BASELINE_IDENTITY = ("algo", "policy", "eval_seed", "episodes", "horizon", "deterministic", "task", "model")


def _baseline_key(meta: dict) -> str | None:
    """A baseline evaluation's identity (the controller, the scenarios, the plant), None for other kinds."""
    if meta.get("kind") != "baseline":
        return None
    return json.dumps([meta.get(k) for k in BASELINE_IDENTITY], sort_keys=True, default=str)


def _complete_config(algo: str, cfg: dict) -> dict:
    """``cfg`` with every key at its value or default (keys added since a run was trained, optional
    sections), so that runs compare key by key; ``cfg`` itself where it is not a valid config of ``algo``."""
    try:
        return runconfig.to_dict(runconfig.from_dict(algo, cfg), complete=True)
    except (ValueError, TypeError, KeyError):
        return cfg


def _run_config(info: layout.RunInfo) -> dict:
    """A run's complete config with every env field filled in: what runs are compared by."""
    return {**_complete_config(info.algo, info.config),
            "env_cfgs": {"task": dataclasses.asdict(info.task), "model": dataclasses.asdict(info.model)}}


def _eval_config(e: EvalRun, resolved: dict[Path, dict]) -> dict:
    """The configuration an evaluation is told apart by: its training run's (the folder itself, its
    parent for ``<run>/shield/eval``, or the run its meta names, e.g. a policy behind the safety
    filter), else the task and model its meta records (baselines, oracles)."""
    for path in (e.path, e.path.parent):
        if path in resolved:
            return resolved[path]
    run = e.meta.get("run")
    if isinstance(run, str) and run:
        path = Path(run)
        if path in resolved:
            return resolved[path]
        try:
            info = layout.read_run(path) if (path / layout.CONFIG_FILE).is_file() else None
        except (OSError, ValueError):
            info = None
        if info is not None:
            return _run_config(info)
    return {"env_cfgs": {"task": e.meta.get("task"), "model": e.meta.get("model")}}


def load_study(root: str | Path) -> Study:
    """Every training run and evaluation below ``root``; a ValueError if there is neither."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory")
    study = Study(root=root)
    resolved: dict[Path, dict] = {}  # configs with every env field filled in, to compare runs
    seen: set[tuple[int, int]] = set()  # hard-linked copies (e.g. a sweep's per-variant views) count once
    copies: set[Path] = set()
    for prog in sorted(root.rglob(layout.PROGRESS_FILE)):
        run = prog.parent
        if layout.EVAL_DIR in run.relative_to(root).parts:
            continue
        if _file_id(prog) in seen:
            copies.add(run)
            continue
        seen.add(_file_id(prog))
        info = layout.read_run(run)
        resolved[run] = _run_config(info)
        study.train.append(TrainRun(path=run, algo=info.algo, seed=info.seed, progress=layout.progress_frame(prog),
                                    config=info.config, meta=layout.read_json(run / layout.META_FILE),
                                    cost_limit=info.cost_limit))
    frames: dict[Path, pd.DataFrame] = {}
    baselines: dict[str, Path] = {}  # one baseline evaluation per identity (a sweep's and evaluate's, say)
    for eps in sorted(root.rglob(f"{layout.EVAL_DIR}/{layout.EPISODES_FILE}")):
        folder = eps.parent.parent
        if _file_id(eps) in seen or folder in copies:  # ... and so do their evaluations
            continue
        seen.add(_file_id(eps))
        meta = layout.read_eval_meta(folder) or {}
        df = pd.read_parquet(eps)
        key = _baseline_key(meta)
        if key is not None and key in baselines:  # the same episodes again: keep the one with more columns
            first = baselines[key]
            if len(df.columns) <= len(frames[first].columns):
                continue
            del frames[first]
            study.evals = [e for e in study.evals if e.path != first]
        if key is not None:
            baselines[key] = folder
        algo = str(meta.get("algo", df["algo"].iloc[0] if len(df) else folder.name))
        study.evals.append(EvalRun(path=folder, algo=algo, seed=int(meta.get("seed", 0)), meta=meta,
                                   baseline=meta.get("kind") in ("baseline", "oracle")))
        frames[folder] = df
    # runs of one algorithm with different configurations (seeds aside) are told apart by a label
    for algo in {r.algo for r in study.train} | {e.algo for e in study.evals}:
        cfgs = {r.path: resolved[r.path] for r in study.train if r.algo == algo}
        cfgs.update({e.path: _eval_config(e, resolved) for e in study.evals if e.algo == algo})
        labels = variant_labels(cfgs)
        for r in study.train:
            if r.algo == algo and labels[r.path]:
                r.algo = algo + labels[r.path]
        for e in study.evals:
            if e.algo == algo and labels[e.path]:
                e.algo = algo + labels[e.path]
                frames[e.path] = frames[e.path].assign(algo=e.algo)
    if not study.train and not study.evals:
        raise ValueError(f"{root}: no training runs ({layout.PROGRESS_FILE}) or evaluations "
                         f"({layout.EVAL_DIR}/{layout.EPISODES_FILE}) at or below it")
    if frames:
        study.episodes = pd.concat(list(frames.values()), ignore_index=True)
        seeds = study.episodes["eval_seed"].unique()
        if len(seeds) > 1:
            raise ValueError(f"{root}: evaluations with different eval seeds {sorted(seeds.tolist())} are not paired; "
                             "re-evaluate with one --eval-seed")
    return study
