"""Training jobs: one algorithm, many seeds (vmapped), run folders, checkpoints and resume.

    from exotherm.experiments.train import train
    runs = train("PPOLag", seeds=[0, 1, 2], out="runs", total_steps=6e6,
                 overrides={"algo_cfgs.clip": "0.2"})

* Everything is validated before anything is written (algorithm, seeds, overrides, steps).
* Each seed has its run folder ``<out>/<algo>/seed-<s>`` (see :mod:`exotherm.rundir`).  A seed
  whose ``done.json`` exists is skipped; a seed with checkpoints resumes from its newest
  intact one (a truncated or corrupt newer one is named in one line, renamed
  ``*.damaged`` and passed over; none intact is an error naming the files), and its
  progress.csv is cut back to that epoch.  A progress.csv that lacks epochs before the
  checkpoint (deleted, or cut short) is an error: the history cannot be rebuilt.
* Seeds at the same epoch are trained together as one vmapped batch; checkpoints every
  ``logger_cfgs.save_model_freq`` epochs and at the end.  The vmap batch size changes
  the float results in the last digits, so a seed's numbers depend on the seeds it is
  batched with.  A kill between two seeds' checkpoint writes leaves the job's seeds at
  different epochs; the rerun then rolls the seeds ahead back to the common epoch (their
  previous checkpoint is kept) so that the job trains in one batch again, and killing a
  job and rerunning the same command ends with the same final parameters, bit for bit, as
  an uninterrupted run.  Where that checkpoint is gone, the seeds train in separate
  batches and the rerun says that their numbers may differ in the last digits.
* DAgger (the ``imitation`` family, :mod:`exotherm.algos.dagger`) trains with its own engine, the
  expert loaded here from ``algo_cfgs.oracle`` (:func:`load_expert`: refused if the oracle's task or
  model differ from the config's); its rounds are the run folder's epochs.  APG (the
  ``analytic-gradient`` family, :mod:`exotherm.algos.apg`) trains with its own engine too.
* ``shield_cfgs.enabled`` (``exotherm train --shield``) trains with the JAX shield of
  :mod:`exotherm.safety.shield` between the agent and the environment (composed here: the
  engine takes it as an injected action filter); progress.csv gains ``Shield/Interventions``
  and ``Shield/MeanAbsDelta``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import yaml
from tqdm.auto import tqdm

from exotherm.algos import registry
from exotherm.algos.apg import APGEngine
from exotherm.algos.apg import check_supported as apg_supported
from exotherm.algos.dagger import DAggerEngine, Expert
from exotherm.algos.dagger import check_supported as dagger_supported
from exotherm.algos.engine import Engine, check_supported
from exotherm.experiments import checkpoint as ckpt
from exotherm.experiments.tensorboard import EventWriter
from exotherm.runconfig import dump_yaml, load_config, parse_sets
from exotherm.rundir import atomic, layout, versions
from exotherm.rundir.oracle_file import load_policy
from exotherm.rundir.policy_file import policy_arrays, write_policy
from exotherm.safety.shield import run_shield
from exotherm.task.config import task_differences

_SEED_RANGE = re.compile(r"^\s*(\d+)\s*-\s*(\d+)\s*$")


def parse_seeds(spec: str | int | list[int] | tuple[int, ...]) -> list[int]:
    """``"0-8"``, ``"0,3,5"``, ``"0-2,7"``, an int or a list -> sorted distinct seeds."""
    if isinstance(spec, bool):
        raise ValueError(f"bad seed spec {spec!r}")
    if isinstance(spec, int):
        items: list[int] = [spec]
    elif isinstance(spec, (list, tuple)):
        items = list(spec)
    elif isinstance(spec, str):
        items = []
        if not spec.strip():
            raise ValueError("bad seed spec '': give e.g. 0-8 or 0,3,5")
        for part in spec.split(","):
            m = _SEED_RANGE.match(part)
            if m:
                lo, hi = int(m.group(1)), int(m.group(2))
                if hi < lo:
                    raise ValueError(f"bad seed spec {spec!r}: range {part.strip()!r} is reversed")
                items.extend(range(lo, hi + 1))
            elif part.strip().isdigit():
                items.append(int(part))
            else:
                raise ValueError(f"bad seed spec {spec!r}: {part.strip()!r} is not a seed or a range "
                                 "(give e.g. 0-8 or 0,3,5)")
    else:
        raise ValueError(f"bad seed spec {spec!r}")
    for s in items:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 or s >= 2**31:
            raise ValueError(f"bad seed {s!r}: seeds are integers in [0, 2**31)")
    if len(set(items)) != len(items):
        raise ValueError(f"bad seed spec {spec!r}: a seed is repeated")
    return sorted(int(s) for s in items)


def parse_steps(value: Any) -> int:
    """A positive integer number of steps from ``6e6``, ``"6e6"``, ``6000000``."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"total steps must be a positive number, got {value!r}") from None
    if not math.isfinite(f) or f <= 0 or f != int(f):
        raise ValueError(f"total steps must be a positive integer, got {value!r}")
    return int(f)


def resolve_config(algo: str, seeds: list[int] | None, total_steps: Any = None,
                   overrides: Mapping[str, Any] | list[str] | None = None, engine: bool = True) -> Any:
    """The validated job config (raises ValueError naming the bad input); ``seeds`` None: the config's.

    ``engine=False`` skips the JAX engine's own checks (the algorithm module and the
    settings it supports), for a config that another backend (OmniSafe) runs.
    """
    registry.check_name(algo)
    ov = parse_sets(overrides)
    if total_steps is not None:
        ov["train_cfgs.total_steps"] = parse_steps(total_steps)
    cfg = load_config(algo, ov)
    if not engine and cfg.shield_cfgs.enabled:
        raise ValueError("shield_cfgs.enabled=true: the shield runs in exotherm's JAX engine only (--backend jax)")
    if engine:
        check_supported(cfg)
        own = {"imitation": dagger_supported, "analytic-gradient": apg_supported}.get(registry.spec(algo).family)
        if own is not None:  # DAgger's and APG's engines: whole episodes, windows that divide them
            own(cfg, cfg.env_cfgs.task)
    seeds = list(cfg.train_cfgs.seeds) if seeds is None else seeds
    return dataclasses.replace(cfg, seed=int(seeds[0]),
                               train_cfgs=dataclasses.replace(cfg.train_cfgs, seeds=tuple(seeds)))


@dataclasses.dataclass
class _Run:
    seed: int
    path: Path
    start_epoch: int = 0
    ckpt: Path | None = None
    rows: list = dataclasses.field(default_factory=list)


def _prepare(cfg: Any, seeds: list[int], out: Path) -> tuple[list[_Run], list[Path]]:
    """Check every run folder; return the runs to train and the finished ones."""
    todo, finished = [], []
    for s in seeds:
        path = layout.run_path(out, cfg.algo, s)
        mine = dump_yaml(dataclasses.replace(cfg, seed=s))
        layout.check_backend(path, "jax", "the JAX engine cannot resume it; use another --out")
        cfg_file = path / layout.CONFIG_FILE
        if cfg_file.exists():
            old = cfg_file.read_text(encoding="utf-8")
            if not same_config(old, mine):
                raise ValueError(f"run folder {path} holds a different config; use another --out or "
                                 "remove it to start over")
        if layout.is_finished(path):
            finished.append(path)
            continue
        todo.append(_Run(seed=s, path=path))
    return todo, finished


def _strip_seeds(yaml_text: str) -> str:
    # the job's seed list may differ between a run and its resumption; the rest may not
    d = yaml.safe_load(yaml_text)
    d.get("train_cfgs", {}).pop("seeds", None)
    return yaml.safe_dump(d, sort_keys=True)


def same_config(old_yaml: str, new_yaml: str) -> bool:
    """Whether two resolved configs (YAML text) are the same run, ignoring the job's seed list."""
    return _strip_seeds(old_yaml) == _strip_seeds(new_yaml)


def _row(metrics: dict[str, np.ndarray], i: int, prev: dict[str, Any] | None, columns: list[str],
         times: dict[str, float]) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for k, v in metrics.items():
        row[k] = float(v[i])
    for k in list(metrics):
        if k.startswith("Loss/"):
            row[f"{k}/Delta"] = row[k] - (prev.get(k, 0.0) if prev else 0.0)
    for k in ("Train/Epoch", "Train/StopIter", "TotalEnvSteps", "Metrics/EpisodesFinished"):
        if k in row:
            row[k] = int(row[k])
    row.update(times)
    return {c: row.get(c, "") for c in columns}


def _history_epochs(run: _Run, start: int) -> list[dict]:
    """The progress rows of epochs 0..start-1; ValueError (one line) if any is missing."""
    path = run.path / layout.PROGRESS_FILE
    _, rows = layout.read_progress(path)
    rows = [row for row in rows if row.get("Train/Epoch") is not None and row["Train/Epoch"] < start]
    have = [int(row["Train/Epoch"]) for row in rows]
    if have != list(range(start)):
        what = "is missing" if not path.exists() else (
            f"holds epochs {_ranges(have)}" if have else "holds no epoch")
        raise ValueError(f"run folder {run.path}: progress.csv {what} but the checkpoint is at epoch {start} "
                         f"(epochs 0-{start - 1} expected): the training history cannot be rebuilt; remove "
                         f"{run.path} to train seed {run.seed} again")
    return rows


def _ranges(xs: list[int]) -> str:
    out, i = [], 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[j] + 1:
            j += 1
        out.append(str(xs[i]) if i == j else f"{xs[i]}-{xs[j]}")
        i = j + 1
    return ",".join(out)


def _plan_resume(todo: list[_Run], algo: str) -> list[Path]:
    """Set each run's start epoch and checkpoint; return the damaged checkpoints to set aside.

    Reads every checkpoint whole and checks every history before anything is written.
    Seeds left at different epochs (a kill between two seeds' checkpoint writes) go back
    to the earliest of them where every seed ahead still has a checkpoint there, so that
    they train in one vmapped batch as in an uninterrupted run (bit-identical results).
    """
    damaged: list[Path] = []
    intact: dict[int, dict[int, Path]] = {}
    for run in todo:
        good, bad = ckpt.intact_checkpoints(run.path)
        intact[run.seed] = dict(good)
        if bad and not good:
            raise ValueError(f"run folder {run.path}: no intact checkpoint: " + "; ".join(m for _, m in bad))
        for p, msg in bad:
            damaged.append(p)
            print(f"{algo} seed {run.seed}: {msg}; set aside as {p.name}.damaged, resuming from "
                  f"{good[-1][1].name}", file=sys.stderr)
        if good:
            run.start_epoch, run.ckpt = good[-1]
    starts = sorted({r.start_epoch for r in todo})
    if len(starts) > 1:
        m = starts[0]
        if all(r.start_epoch == m or m == 0 or m in intact[r.seed] for r in todo):
            for r in todo:
                if r.start_epoch != m:
                    print(f"{algo} seed {r.seed}: resuming from epoch {m} (not {r.start_epoch}) with the job's other "
                          "seeds, so that they train in one vmapped batch as in an uninterrupted run")
                    r.start_epoch, r.ckpt = m, intact[r.seed].get(m)
        else:
            at = ", ".join(f"seed {r.seed} at epoch {r.start_epoch}" for r in todo)
            print(f"{algo}: the seeds resume at different epochs ({at}) and train in separate vmapped batches: "
                  "their numbers may differ in the last digits from an uninterrupted run")
    for run in todo:
        run.rows = _history_epochs(run, run.start_epoch) if run.start_epoch > 0 else []
    return damaged


def _write_done(run: _Run, rows: list[dict], epochs: int, spe: int) -> None:
    last = rows[-1] if rows else {}
    atomic.atomic_write_json(run.path / layout.DONE_FILE, {
        "epochs": epochs, "total_env_steps": epochs * spe,
        "final": {k: last.get(k) for k in ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen",
                                           "Metrics/LagrangeMultiplier") if k in last},
        "wall_time_s": last.get("Time/Total"),
    })


def _write_checkpoint(run: _Run, epoch: int, carry_one: Any, cfg: Any) -> None:
    ckpt.save(run.path, epoch, carry_one)
    actor, norm = carry_one.algo.params.actor, carry_one.norms.obs
    write_policy(run.path, policy_arrays(actor["mean"], log_std=actor["log_std"], obs_mean=norm.mean,
                                         obs_std=norm.std, obs_count=norm.count,
                                         obs_normalize=cfg.algo_cfgs.obs_normalize,
                                         activation=cfg.model_cfgs.actor.activation, epoch=epoch,
                                         jump_detector=cfg.algo_cfgs.observe_jump is True))


def _dp_act(pol: Any, tabs: Any, ca: Any, T: Any, t: Any, jumped: Any) -> Any:
    return pol.act(ca, T, t, jumped, tabs)


def load_expert(cfg: Any, relative_to: str | Path | None = None) -> Any:
    """DAgger's expert: the DP reward-optimal policy of ``algo_cfgs.oracle`` (ValueError, one line, if
    the folder is not given, not an oracle, or solved for another task or model than ``cfg``'s).

    A relative ``algo_cfgs.oracle`` is a folder below ``relative_to`` (None: the working directory).
    """
    folder = cfg.algo_cfgs.oracle
    if folder is None:
        raise ValueError(f"{cfg.algo} needs its expert: --set algo_cfgs.oracle=DIR (an `exotherm oracle` folder "
                         "of the same task and model)")
    if relative_to is not None and not Path(folder).is_absolute():
        folder = Path(relative_to) / folder
    pol = load_policy(folder, "reward")
    task, model = cfg.env_cfgs.task, cfg.env_cfgs.model
    diff = task_differences(task, pol.task)
    if diff or pol.model != model:
        raise ValueError(f"algo_cfgs.oracle {folder}: solved for another task or model than the config's "
                         f"(differs in {', '.join(diff) or 'the model'})")
    return Expert(act=functools.partial(_dp_act, pol), tabs=pol.tabs)


def train(algo: str, seeds: Any = (0,), out: str | Path = "runs", total_steps: Any = None,
          overrides: Mapping[str, Any] | list[str] | None = None, progress: bool = True,
          stop_after_epochs: int | None = None, csv_every_s: float = 2.0,
          relative_to: str | Path | None = None) -> list[Path]:
    """Train (or resume) ``algo`` for ``seeds`` (None: the config's ``train_cfgs.seeds``); return the run folders.

    ``stop_after_epochs`` stops this call after that many epochs as if the job had been
    killed (for tests of resumption): no final checkpoint, no done.json.  ``relative_to``: the
    folder a relative ``algo_cfgs.oracle`` lies below (None: the working directory; a sweep's
    units give their output root, so that the config, and its hash, name no absolute path).
    """
    cfg = resolve_config(algo, None if seeds is None else parse_seeds(seeds), total_steps, overrides)
    seeds = list(cfg.train_cfgs.seeds)
    imitation = registry.spec(algo).family == "imitation"
    if imitation and cfg.shield_cfgs.enabled:
        raise ValueError(f"shield_cfgs.enabled=true: {algo} imitates its expert without a shield in the loop")
    analytic = registry.spec(algo).family == "analytic-gradient"
    if analytic and cfg.shield_cfgs.enabled:
        raise ValueError(f"shield_cfgs.enabled=true: {algo} differentiates the plain reactor, no shield in the loop")
    expert = load_expert(cfg, relative_to) if imitation else None
    out = atomic.check_writable_dir(out, "out")
    todo, finished = _prepare(cfg, seeds, out)
    if progress and finished:
        print(f"{algo}: {len(finished)} finished run(s) skipped: {', '.join(p.name for p in finished)}")
    if not todo:
        return [layout.run_path(out, algo, s) for s in seeds]
    damaged = _plan_resume(todo, algo)  # every check before the first write

    action_filter = filter_data = None
    if cfg.shield_cfgs.enabled:
        sc = cfg.shield_cfgs
        action_filter, filter_data, _ = run_shield(cfg.env_cfgs.model, cfg.env_cfgs.task, sc.margin, sc.noise_sigmas,
                                                   progress, safe_set=sc.safe_set)
    if expert is not None:
        engine: Any = DAggerEngine(cfg, expert)
    elif analytic:
        engine = APGEngine(cfg)
    else:
        engine = Engine(cfg, action_filter=action_filter, filter_data=filter_data)
    template = None
    for path in damaged:  # passed over: keep the evidence, out of the way of pruning and of `latest`
        path.replace(path.with_name(path.name + ".damaged"))
    groups: dict[int, list[_Run]] = {}
    for run in todo:
        groups.setdefault(run.start_epoch, []).append(run)

    for run in todo:  # write the run folder's description before training starts
        atomic.atomic_write_text(run.path / layout.CONFIG_FILE, dump_yaml(dataclasses.replace(cfg, seed=run.seed)))
        meta_file = run.path / layout.META_FILE
        if not meta_file.exists():
            atomic.atomic_write_json(meta_file, versions.run_meta(algo, run.seed, seeds, {
                "total_steps": cfg.train_cfgs.total_steps, "epochs": engine.epochs,
                "steps_per_epoch": cfg.algo_cfgs.steps_per_epoch}))

    stop_budget = stop_after_epochs
    for start, group in sorted(groups.items()):
        if start >= engine.epochs:  # killed after its final checkpoint, before done.json
            for r in group:
                _write_done(r, r.rows, engine.epochs, cfg.algo_cfgs.steps_per_epoch)
            continue
        carry = engine.init([r.seed for r in group])
        if start > 0:
            if template is None:
                template = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), carry)
            loaded = []
            for r in group:
                epoch, one = ckpt.load(r.ckpt, template)
                if epoch != start:
                    raise ValueError(f"checkpoint {r.ckpt} says epoch {epoch}, its name says {start}")
                loaded.append(one)
            carry = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *loaded)
            carry = jax.device_put(carry)
        stopped = _train_group(engine, cfg, group, carry, start, progress, stop_budget, csv_every_s)
        if stopped is not None:
            stop_budget = stopped
            if stop_budget <= 0:
                break
    return [layout.run_path(out, algo, s) for s in seeds]


def _train_group(engine: Any, cfg: Any, group: list[_Run], carry: Any, start: int, progress: bool,
                 stop_budget: int | None, csv_every_s: float) -> int | None:
    n = len(group)
    spe = cfg.algo_cfgs.steps_per_epoch
    freq = max(int(cfg.logger_cfgs.save_model_freq), 1)
    epochs = engine.epochs
    columns: list[str] | None = None
    writers = None
    if cfg.logger_cfgs.use_tensorboard:
        writers = [EventWriter(r.path) for r in group]
    t_prev = [r.rows[-1].get("Time/Total", 0.0) if r.rows else 0.0 for r in group]
    t0 = time.time()
    last_csv = 0.0
    bar = None
    if progress:
        bar = tqdm(total=(epochs - start) * spe * n, unit="step", unit_scale=True, dynamic_ncols=True, mininterval=1.0,
                   desc=f"{cfg.algo} seeds {','.join(str(r.seed) for r in group)}")
    try:
        for epoch in range(start, epochs):
            if stop_budget is not None and stop_budget <= 0:
                return 0
            te = time.time()
            carry, metrics = engine.epoch(carry)
            metrics = jax.device_get(metrics)
            dt = time.time() - te
            if columns is None:
                columns = engine.columns(list(metrics))
            for i, r in enumerate(group):
                prev = r.rows[-1] if r.rows else None
                times = {"Time/Total": t_prev[i] + (time.time() - t0), "Time/Epoch": dt, "Time/FPS": spe / dt}
                r.rows.append(_row(metrics, i, prev, columns, times))
            done = epoch + 1 == epochs
            save = done or (epoch + 1) % freq == 0
            # progress.csv before the checkpoint: a process killed between the two leaves the history
            # ahead of the checkpoint (resume truncates it), never behind (resume could not rebuild it)
            if save or time.time() - last_csv >= csv_every_s:
                for i, r in enumerate(group):
                    layout.write_progress(r.path / layout.PROGRESS_FILE, columns, r.rows)
                    if writers is not None:
                        writers[i].set_rows(r.rows)
                        writers[i].write()
                last_csv = time.time()
            if save:
                host = jax.device_get(carry)
                for i, r in enumerate(group):
                    one = jax.tree_util.tree_map(lambda x, i=i: np.asarray(x[i]), host)
                    _write_checkpoint(r, epoch + 1, one, cfg)
            if done:
                for r in group:
                    _write_done(r, r.rows, epochs, spe)
            if bar is not None:
                post = {"steps/s": f"{n * spe / dt:,.0f}",
                        "EpRet": f"{np.nanmean(metrics['Metrics/EpRet']):.1f}",
                        "EpCost": f"{np.nanmean(metrics['Metrics/EpCost']):.1f}"}
                if "Metrics/LagrangeMultiplier" in metrics:
                    post["lambda"] = f"{np.mean(metrics['Metrics/LagrangeMultiplier']):.3f}"
                bar.set_postfix(post, refresh=False)
                bar.update(n * spe)
            if stop_budget is not None:
                stop_budget -= 1
    finally:
        if bar is not None:
            bar.close()
    return stop_budget
