"""The stages of ``exotherm reproduce``: train, the DP oracle, evaluate (locally), or train + evaluate on Ray.

Each stage skips what a previous invocation finished and adds its wall time to the
:class:`~exotherm.experiments.reproduce.record.Record`.  The oracle's folders and tasks, and DAgger's
expert among them (:data:`EXPERT_MODE`, :func:`expert_override`), are decided here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from exotherm.algos import registry
from exotherm.experiments.reproduce.presets import ORACLE_LEVELS, Preset
from exotherm.experiments.reproduce.record import Record, fmt_s
from exotherm.model.params import CSTRParams
from exotherm.oracle.frontier import DEFAULT_LAMBDAS
from exotherm.oracle.grid import Resolution
from exotherm.runconfig import load_config
from exotherm.rundir import layout
from exotherm.rundir.layout import ORACLE_DIR, RUNS_DIR
from exotherm.task.config import TaskConfig, task_differences

#: The oracle folder DAgger imitates: the eval-mode one.  DAgger.yaml trains on the protocol's task
#: (``mode: eval``: the disturbance in steps 60-80, no early end), and that folder is solved for it (the
#: evaluation horizon); the train-mode folder's task ends an episode above T_hard and draws the
#: disturbance in steps 40-60, so ``load_expert`` refuses it.
EXPERT_MODE = "eval"

_SPE: dict[str, int] = {}


def _spe(u: Any) -> int:
    """Steps per epoch of a unit's config."""
    if u.uid not in _SPE:
        _SPE[u.uid] = int(load_config(u.algo, dict(u.overrides)).algo_cfgs.steps_per_epoch)
    return _SPE[u.uid]


def _steps_done(u: Any, root: Path) -> int:
    """Env steps of the unit's seeds already trained (finished runs, else the latest checkpoint)."""
    from exotherm.experiments.checkpoint import list_checkpoints

    epochs = 0
    for run in u.run_dirs(root):
        if layout.is_finished(run):
            epochs += u.epochs
            continue
        ck = list_checkpoints(run)
        if ck:
            epochs += ck[-1][0]
    return epochs * _spe(u)


def _unit_steps(u: Any) -> int:
    return u.epochs * _spe(u) * len(u.seeds)


def train_stage(units: Sequence[Any], root: Path, rec: Record, say: Callable[[str], None],
                 progress: bool) -> None:
    from exotherm.experiments import sweep

    total = sum(_unit_steps(u) for u in units)
    t0 = time.time()
    trained_steps = 0
    for i, u in enumerate(units, 1):
        runs = u.run_dirs(root)
        done = sum(_steps_done(v, root) for v in units)
        pct = 100.0 * done / total if total else 100.0
        if all(layout.is_finished(r) for r in runs):
            say(f"[reproduce] train {i}/{len(units)}: {u.algo} seeds {seeds_text(u.seeds)}: finished before, skipped "
                f"(overall {pct:.0f}% of {total:,} env steps)")
            rec.inv["skipped_training"].append(u.algo)
            continue
        elapsed = time.time() - t0
        eta = ""
        if trained_steps > 0:
            eta = f", about {fmt_s(elapsed / trained_steps * (total - done))} left"
        say(f"[reproduce] train {i}/{len(units)}: {u.algo} seeds {seeds_text(u.seeds)} ({u.epochs} epochs) -- "
            f"overall {done:,} of {total:,} env steps done ({pct:.0f}%), stage time {fmt_s(elapsed)}{eta}")
        before = _steps_done(u, root)
        with rec.timed("train", "train_s", u.algo):
            sweep.train_unit(u, root, progress=progress)
        trained_steps += _steps_done(u, root) - before
        rec.inv["trained"].append(u.algo)
        rec.write()


def seeds_text(seeds: Sequence[int]) -> str:
    """Seeds as ``0-8`` (a range) or ``0,3,5``."""
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}-{s[-1]}"
    return ",".join(str(x) for x in s)


def eval_stage(units: Sequence[Any], root: Path, rec: Record, preset: Preset, say: Callable[[str], None],
                progress: bool) -> None:
    from exotherm.evaluation.controllers import BASELINE_ALGO
    from exotherm.experiments import sweep

    baselines = sweep.baseline_jobs(units)
    n = len(units) + len(baselines)
    for i, u in enumerate(units, 1):
        if sweep.unit_finished(u, root):
            say(f"[reproduce] evaluate {i}/{n}: {u.algo}: evaluated before, skipped")
            rec.inv["skipped_evaluation"].append(u.algo)
            continue
        say(f"[reproduce] evaluate {i}/{n}: {u.algo} seeds {seeds_text(u.seeds)} x {preset.episodes} episodes")
        with rec.timed("evaluate", "evaluate_s", u.algo):
            sweep.evaluate_unit(u, root, progress=progress)
        rec.inv["evaluated"].append(u.algo)
        rec.write()
    for j, b in enumerate(baselines, len(units) + 1):
        if sweep.job_finished(b, root):
            say(f"[reproduce] evaluate {j}/{n}: PI baseline: evaluated before, skipped")
            rec.inv["skipped_evaluation"].append(BASELINE_ALGO)
            continue
        say(f"[reproduce] evaluate {j}/{n}: PI baseline on the same {preset.episodes} scenarios")
        with rec.timed("evaluate", "evaluate_s", BASELINE_ALGO):
            sweep.run_baseline(b, root)
        rec.inv["evaluated"].append(BASELINE_ALGO)
        rec.write()
    dp_eval(root, rec, preset, say, progress)


def steps_per_epoch(preset: Preset) -> int | dict[str, int]:
    """The preset's ``steps_per_epoch`` as the sweep's value: one number, or ``{algo: steps}`` where an
    algorithm simulates whole episodes (DAgger, APG) and gets it rounded down to a multiple of its
    horizon (quick: 5000 -> 4800, 16 episodes of 300), at least one episode."""
    from exotherm.experiments.sweep import resolve_key

    spe = int(preset.steps_per_epoch)
    per = {}
    for a in preset.algorithms:
        per[a] = spe
        if registry.spec(a).whole_episodes:
            ov = {k: v for key, v in preset.set.items() if (k := resolve_key(key, a)) is not None}
            h = int(load_config(a, ov).env_cfgs.task.horizon)
            per[a] = max(spe // h, 1) * h
    values = set(per.values())
    return values.pop() if len(values) == 1 else per  # one value for all (whole-episode learners only: theirs)


def oracle_dir(mode: str) -> str:
    """The DP oracle's folder of ``mode`` ("train", "eval"), relative to the reproduction's root."""
    return f"{RUNS_DIR}/{ORACLE_DIR}/{mode}"


def imitators(algorithms: Sequence[str]) -> list[str]:
    """The algorithms among ``algorithms`` that imitate the DP (the ``imitation`` family: DAgger)."""
    return [a for a in algorithms if registry.spec(a).family == "imitation"]


def expert_override(algorithms: Sequence[str]) -> dict[str, str]:
    """``{"algo_cfgs.oracle": "runs/oracle/eval"}`` where an algorithm imitates the DP, else ``{}``.

    Relative to the reproduction's root (the sweep's units resolve it there): the units' configs and
    hashes are the same wherever the folder lies, so a moved folder resumes.
    """
    return {"algo_cfgs.oracle": oracle_dir(EXPERT_MODE)} if imitators(algorithms) else {}


def oracle_tasks(units: Sequence[Any], preset: Preset) -> dict[str, tuple[TaskConfig, CSTRParams]]:
    """``{mode: (task, model)}`` the oracle folders are solved for: the task of the first unit that trains
    in train mode (else of the first unit) in train mode, and the protocol's task of it (eval mode, the
    preset's evaluation horizon)."""
    from exotherm.evaluation.scenarios import eval_task  # lazy: exotherm.evaluation loads pandas (the CLI's parser)

    envs = [(TaskConfig(**u.env["task"]), CSTRParams(**u.env["model"])) for u in units]
    task, model = next((e for e in envs if e[0].mode == "train"), envs[0])
    return {"train": (task.replace(mode="train"), model), "eval": (eval_task(task, preset.horizon), model)}


def check_expert(units: Sequence[Any], preset: Preset) -> None:
    """ValueError (one line) unless the :data:`EXPERT_MODE` oracle is an expert for every imitating unit:
    its task and model those of the unit's training (what the policy observes aside), as ``load_expert``
    checks when the unit trains."""
    task, model = oracle_tasks(units, preset)[EXPERT_MODE]
    for u in units:
        if not imitators([u.algo]):
            continue
        mine = TaskConfig(**u.env["task"])
        diff = [f"{k} {getattr(mine, k)} there, {getattr(task, k)} in the oracle" for k in task_differences(mine, task)]
        if diff or CSTRParams(**u.env["model"]) != model:
            raise ValueError(f"{u.algo} imitates the {EXPERT_MODE}-mode oracle, solved for the evaluation task, but "
                             f"trains on another task or model (differs in {'; '.join(diff) or 'the model'}); "
                             "give horizon=N with task.horizon=N")


def dp_eval(root: Path, rec: Record, preset: Preset, say: Callable[[str], None], progress: bool) -> None:
    """The DP policies of the eval-mode oracle on the same scenarios (``runs/DP-*``), if it was solved."""
    from exotherm.experiments import evaluate as ev

    oracle = root / oracle_dir("eval")
    if ORACLE_LEVELS[preset.oracle] is None or not oracle.is_dir():
        return
    if ev.oracle_evaluated(oracle, root / RUNS_DIR, preset.episodes, preset.eval_seed, preset.horizon):
        say("[reproduce] evaluate DP policies: evaluated before, skipped")
        return
    say(f"[reproduce] evaluate DP policies (true state and noisy observation) on the same {preset.episodes} scenarios")
    with rec.timed("evaluate", "evaluate_s", "DP"):
        ev.evaluate_oracle(oracle, root / RUNS_DIR, episodes=preset.episodes, eval_seed=preset.eval_seed,
                           horizon=preset.horizon, progress=progress)
    rec.write()


def oracle_stage(units: Sequence[Any], root: Path, rec: Record, preset: Preset, say: Callable[[str], None]) -> None:
    """The DP frontier of the units' task (:func:`oracle_tasks`), train and eval mode, into
    ``runs/oracle/{train,eval}`` (resumable; needs no trained run, so it can run before training)."""
    level = ORACLE_LEVELS[preset.oracle]
    if level is None:
        return
    from exotherm.experiments.oracle import run_oracle, same_oracle

    n_ca, dT, n_a, lambdas = level
    res = Resolution(n_ca=n_ca, dT=dT, dT_hot=3 * dT, n_actions=n_a)
    for mode, (task, model) in oracle_tasks(units, preset).items():
        out = root / oracle_dir(mode)
        if same_oracle(out, task, model, res, lambdas or DEFAULT_LAMBDAS):
            say(f"[reproduce] oracle {mode} mode: solved before, skipped")
            continue
        say(f"[reproduce] oracle {mode} mode: DP frontier on a {n_ca}-point C_A x {dT:g} K grid, "
            f"{n_a} actions, {len(lambdas or DEFAULT_LAMBDAS)} lambdas")
        with rec.timed("oracle", "oracle_s", mode):
            run_oracle("lagrangian", mode, out, lambdas=lambdas or DEFAULT_LAMBDAS, task=task, model=model,
                       resolution=res, progress=lambda m, mode=mode: say(f"[reproduce] oracle {mode}: {m}"))
        rec.write()


def ray_stage(spec: Any, units: Sequence[Any], root: Path, rec: Record, address: str | None,
               say: Callable[[str], None], progress: bool) -> None:
    from exotherm.experiments import sweep

    say(f"[reproduce] train + evaluate on Ray: {len(units)} unit(s) "
        f"({'cluster at ' + address if address else 'a local Ray instance'})")
    with rec.timed("train+evaluate (Ray)"):
        result = sweep.run_grid(units, root, address=address, storage=spec.storage, max_retries=spec.max_retries,
                                progress=progress, spec=spec, echo=say if progress else None)
    rec.inv["trained"] = list(result.completed)
    rec.inv["skipped_training"] = list(result.skipped)
    rec.write()
    say(result.summary())
    if result.failed:
        raise RuntimeError(f"{len(result.failed)} unit(s) failed: " + "; ".join(
            f"{k}: {v}" for k, v in result.failed.items()) + " -- rerun the same command to retry them")
