"""``exotherm reproduce``: the whole study -- train every algorithm over its seeds, evaluate, report.

    exotherm reproduce --preset quick  [--out runs/quick]
    exotherm reproduce --preset paper  [--out runs/paper] [--ray [--address ADDR]]
    exotherm reproduce --preset quick --algos PPO,PPOLag --seeds 0-1 --total-steps 2e4 \\
        --set steps_per_epoch=1000 --set algo_cfgs.update_iters=10

Stages (``OUT`` is ``--out``):

1. **train** -- every algorithm over the preset's seeds, unit by unit, with the sweep's
   :func:`~exotherm.experiments.sweep.unit.train_unit` (the engine's
   :func:`exotherm.experiments.train.train`; all seeds of an algorithm vmapped in one job,
   the engine's progress bar per job); an algorithm whose runs are all finished is not
   started again, an unfinished one resumes from its checkpoints (the engine does this).
2. **evaluate** -- :func:`~exotherm.experiments.sweep.unit.evaluate_unit`, the protocol of
   :mod:`exotherm.experiments.evaluate` (deterministic
   policy, 100 episodes per seed, one common scenario set), and the PI baseline on the same
   scenarios; runs already evaluated with the same settings are skipped.
3. **report** -- :func:`exotherm.reports.report.build_report` into ``OUT/report/`` (always
   rebuilt: it is cheap), with the wall time of every stage.

Between training and evaluation the **oracle** stage solves the DP frontier of the units' task in train and
eval mode (``runs/oracle/{train,eval}``; the preset's ``oracle`` level, ``none``: skipped).  With DAgger
among the algorithms it runs first: DAgger imitates the eval-mode folder's reward-optimal policy (its
``algo_cfgs.oracle``, a path relative to ``OUT``; :func:`~exotherm.experiments.reproduce.stages.expert_override`),
and ``oracle=none`` with DAgger is an error.  DAgger and APG simulate whole episodes: their epoch is the
preset's ``steps_per_epoch`` rounded down to a multiple of their horizon.

With ``--ray`` stages 1 and 2 run as the units of :mod:`exotherm.experiments.sweep` (one unit
= one algorithm's seed chunk trained, then evaluated) on a local Ray instance or on the
cluster at ``--address``; the run folders are the same, so a reproduction started one way
can be resumed the other.

Layout, shared with ``exotherm sweep`` (deterministic, never a timestamp)::

    OUT/reproduce.json                         preset, stage wall times, versions (atomic writes)
    OUT/sweep.json                             the units (sweep.write_manifest)
    OUT/runs/<algo>-<config hash>/<algo>/seed-<s>/   run folders, evaluation in eval/
    OUT/runs/PI-baseline-<hash>/eval/          the PI baseline on the same scenarios
    OUT/report/                                tables, figures, report.html

Presets are data (:class:`Preset`, :data:`PRESETS`); ``--set KEY=VALUE`` sets a preset field
by its bare name (``--set steps_per_epoch=1000``, ``--set episodes=20``) or, in the one grammar of
every command (:mod:`exotherm.runconfig.overrides`), a config key of every algorithm that has it
(``--set algo_cfgs.update_iters=10``, ``--set task.termination_penalty=100``, ``--set cost_limit=40``);
``--algos``, ``--seeds`` and ``--total-steps`` are shorthands.
Everything is validated before anything is written.  A reproduction folder holds one
preset: rerunning into it with a different resolved preset is an error (use another
``--out``).

Presets: :mod:`~exotherm.experiments.reproduce.presets`; the record ``reproduce.json``:
:mod:`~exotherm.experiments.reproduce.record`; the stages: :mod:`~exotherm.experiments.reproduce.stages`.
No JAX is imported at module level (the CLI builds its parser from here).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exotherm.experiments.reproduce import stages
from exotherm.experiments.reproduce.presets import (
    ORACLE_LEVELS,
    PRESET_FIELDS,
    PRESETS,
    Preset,
    preset_dict,
    resolve_preset,
    validate_preset,
)
from exotherm.experiments.reproduce.record import Record, fmt_s
from exotherm.experiments.reproduce.stages import seeds_text
from exotherm.rundir.atomic import check_writable_dir
from exotherm.rundir.layout import ORACLE_DIR, REPORT_DIR, REPRODUCE_FILE, RUNS_DIR

__all__ = ["ORACLE_LEVELS", "PRESETS", "PRESET_FIELDS", "REPORT_DIR", "REPRODUCE_FILE", "Preset", "ReproduceResult",
           "identity", "plan", "preset_dict", "reproduce", "resolve_preset", "sweep_spec_dict", "validate_preset"]


def sweep_spec_dict(preset: Preset, ray: bool = False) -> dict[str, Any]:
    """The preset as an ``exotherm sweep`` spec (one grid point: every algorithm at its config)."""
    fixed = {**preset.set, **stages.expert_override(preset.algorithms)}
    if preset.steps_per_epoch is not None:
        fixed["algo_cfgs.steps_per_epoch"] = stages.steps_per_epoch(preset)
    if preset.save_model_freq is not None:
        fixed["logger_cfgs.save_model_freq"] = preset.save_model_freq
    spu = len(preset.seeds) if not ray or preset.seeds_per_unit is None else preset.seeds_per_unit
    return {"name": f"reproduce-{preset.name}", "algorithms": list(preset.algorithms), "seeds": list(preset.seeds),
            "seeds_per_unit": spu, "total_steps": preset.total_steps, "set": fixed,
            "evaluate": {"episodes": preset.episodes, "eval_seed": preset.eval_seed, "horizon": preset.horizon},
            "num_cpus": preset.num_cpus}


def plan(preset: Preset, ray: bool = False) -> tuple[Any, list[Any]]:
    """(sweep spec, units) of the preset; ValueError naming a bad config override, or an imitating
    algorithm (DAgger) whose task the eval-mode oracle is not solved for."""
    from exotherm.experiments import sweep

    try:
        spec = sweep.load_spec(sweep_spec_dict(preset, ray))
    except ValueError as e:
        msg = str(e).removeprefix("sweep spec: ").replace("of the sweep", "of this reproduction")
        raise ValueError(msg) from None
    units = sweep.plan_units(spec)
    stages.check_expert(units, preset)
    return spec, units


def identity(preset: Preset, units: Sequence[Any]) -> dict[str, Any]:
    """What makes two reproductions the same: the configs (hashes), seeds and evaluation settings."""
    return {"configs": sorted({f"{u.algo}-{u.config_hash}" for u in units}), "seeds": list(preset.seeds),
            "evaluate": {"episodes": preset.episodes, "eval_seed": preset.eval_seed, "horizon": preset.horizon}}


def _describe_difference(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    diff = [k for k in new if old.get(k) != new.get(k)]
    parts = []
    for k in diff:
        if k == "configs":
            gone = sorted(set(old.get(k, [])) - set(new[k]))
            came = sorted(set(new[k]) - set(old.get(k, [])))
            parts.append(f"configs (there: {', '.join(gone) or '-'}; now: {', '.join(came) or '-'})")
        else:
            parts.append(f"{k} (there: {old.get(k)}; now: {new[k]})")
    return "; ".join(parts)


def _foreign_folders(root: Path, units: Sequence[Any]) -> list[str]:
    """Config folders under ``root/runs`` that belong to none of ``units`` (nor their PI baselines)."""
    from exotherm.experiments import sweep

    runs = root / RUNS_DIR
    if not runs.is_dir():
        return []
    from exotherm.evaluation.controllers import DP_ALGOS

    mine = {u.name for u in units} | {b.name for b in sweep.baseline_jobs(units)} | {ORACLE_DIR, *DP_ALGOS}
    return sorted(p.name for p in runs.iterdir() if p.is_dir() and p.name not in mine)


@dataclass
class ReproduceResult:
    out: Path
    report: Path | None
    preset: Preset
    record: dict[str, Any]
    wall_s: float

    def summary(self) -> str:
        inv = self.record["invocations"][-1]
        st = inv["stages"]
        p = self.preset
        lines = [f"reproduce {p.name}: {len(p.algorithms)} algorithm(s) x {len(p.seeds)} seed(s) x "
                 f"{p.total_steps:,} env steps, {p.episodes} evaluation episodes per seed, in {fmt_s(self.wall_s)}"]
        cpu = inv.get("cpu_s", {})
        lines.append("  stage wall times (this invocation): " + ", ".join(
            f"{k} {v:.1f} s (CPU {cpu.get(k, 0.0):.1f} s)" for k, v in st.items()))
        load = inv.get("load_average_at_start")
        if load:
            lines.append(f"  load average at start: {load[0]:.2f} on {os.cpu_count()} CPUs")
        if len(self.record["invocations"]) > 1:
            lines.append("  summed over all invocations: " + ", ".join(
                f"{k} {v:.1f} s" for k, v in self.record["stages"].items()))
        if inv["skipped_training"] or inv["skipped_evaluation"]:
            lines.append(f"  skipped (finished before): training {', '.join(inv['skipped_training']) or '-'}; "
                         f"evaluation {', '.join(inv['skipped_evaluation']) or '-'}")
        lines.append(f"  record: {self.out / REPRODUCE_FILE}")
        if self.report is not None:
            lines.append(f"  report: {self.report}")
        return "\n".join(lines)


def reproduce(preset: str | Preset = "quick", out: str | os.PathLike | None = None, ray: bool = False,
              address: str | None = None, sets: Sequence[str] | Mapping[str, Any] = (),
              algos: Any = None, seeds: Any = None, total_steps: Any = None, progress: bool = True,
              echo: Callable[[str], None] | None = None) -> ReproduceResult:
    """Train, evaluate and report the preset into ``out`` (default ``runs/<preset>``); resumable.

    Everything is validated before anything is written (unknown preset or algorithm, bad
    seeds or overrides, a folder holding another preset).
    """
    t_start = time.time()
    if address and not ray:
        raise ValueError("address names the Ray cluster to run on, which needs ray=True (exotherm reproduce --ray)")
    if isinstance(preset, Preset):
        if sets or algos is not None or seeds is not None or total_steps is not None:
            raise ValueError("give overrides with a preset name, not with a Preset object")
        p = validate_preset(preset)
    else:
        p = resolve_preset(str(preset), sets, algos, seeds, total_steps)

    root = check_writable_dir(out if out is not None else f"runs/{p.name}", "out")
    spec, units = plan(p, ray=ray)
    ident = identity(p, units)
    old = None
    rec_path = root / REPRODUCE_FILE
    if rec_path.exists():
        try:
            old = json.loads(rec_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            raise ValueError(f"{rec_path} is not readable JSON; remove it (the run folders are kept) or use "
                             "another --out") from None
        if old.get("identity") != ident:
            raise ValueError(f"{root} holds a reproduction of another preset (differs in: "
                       f"{_describe_difference(old.get('identity', {}), ident)}); use another --out or remove it")
    say = echo or print
    say(f"[reproduce] preset {p.name}: {', '.join(p.algorithms)} x seeds {seeds_text(p.seeds)} x {p.total_steps:,} env "
        f"steps ({p.steps_per_epoch or 'config'} per epoch), evaluation {p.episodes} episodes per seed "
        f"(eval seed {p.eval_seed}) -> {root}")
    if PRESETS.get(p.name) == p and p.budget:
        say(f"[reproduce] budget: {p.budget}")
    from exotherm.experiments import sweep

    foreign = _foreign_folders(root, units)
    if foreign:
        raise ValueError(f"{root / RUNS_DIR} holds run folders that are not this preset's ({', '.join(foreign)}); "
                   "use another --out or remove them")
    root.mkdir(parents=True, exist_ok=True)
    rec = Record(root, p, units, ident, "ray" if ray else "local", address, old)
    status = "failed"
    report_path = None
    expert_first = bool(stages.imitators(p.algorithms))  # DAgger trains on the oracle's policy
    try:
        if expert_first:
            stages.oracle_stage(units, root, rec, p, say)
        if ray:
            stages.ray_stage(spec, units, root, rec, address, say, progress)
        else:
            sweep.write_manifest(units, root, spec)
            stages.train_stage(units, root, rec, say, progress)
        if not expert_first:
            stages.oracle_stage(units, root, rec, p, say)
        if ray:
            stages.dp_eval(root, rec, p, say, progress)
        else:
            stages.eval_stage(units, root, rec, p, say, progress)
        say(f"[reproduce] report -> {root / REPORT_DIR}")
        from exotherm.reports.report import build_report

        with rec.timed("report"):
            res = build_report(root / RUNS_DIR, root / REPORT_DIR, reps=p.reps, progress=progress,
                               stage_times=rec.report_rows())
        report_path = res.html
        status = "complete"
    except KeyboardInterrupt:
        status = "interrupted"
        say("[reproduce] interrupted: run the same command again to resume (nothing finished is recomputed)")
        raise
    finally:
        rec.finish(status)
    return ReproduceResult(out=root, report=report_path, preset=p, record=rec.data, wall_s=time.time() - t_start)
