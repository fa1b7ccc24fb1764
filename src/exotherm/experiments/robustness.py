"""``exotherm robustness SPEC.yaml --runs DIR``: every controller on perturbed plants (issue 12).

    exotherm robustness docs/examples/robustness.yaml --runs runs/study --episodes 30

The spec (:func:`~exotherm.experiments.robustness_spec.load_spec`, validated; errors name the field)
lists perturbations of the plant
(:mod:`exotherm.evaluation.perturbations`): one-at-a-time lines (``kind`` + ``values``) and
two-axis grids (``grid: [{kind, values}, {kind, values}]``, the full product).  At every point
the SAME scenarios (common random numbers of the point's task, :mod:`~exotherm.evaluation.scenarios`)
are rolled out by the protocol (:func:`exotherm.evaluation.protocol.rollout`) for every trained
run below ``--runs`` (the seeds of an algorithm stacked, as ``exotherm evaluate`` does), the PI
baseline and, when the spec asks for them, the NMPC and controllers behind the predictive safety
filter or the JAX shield (``<name>+filter``, ``<name>+shield``, guarding the DP's set of the NOMINAL
task: under ``disturbance_window`` they keep assuming the nominal window) -- all built for the NOMINAL
plant -- and, with ``controllers.dp``, the DP of each point's own plant (``DP-plant``: what was
achievable there, its episodes carrying the DP's per-scenario verdict of that plant, from which the
summary counts every row's avoidable steps above T_hard; none at an actuator point, whose lag or
bias the DP's state does not hold) beside the nominal plant's DP (``DP-nominal``).  The JAX
rollouts take the perturbed plant as data (one compiled function for all points); the nominal point
is rolled out exactly as ``exotherm evaluate`` does, so its numbers are those of the protocol.

Output (``--out``, default ``<runs>/robustness``; see ``docs/evaluation.md``)::

    plan.json                               the validated spec and its points
    points/<point>/<controller>.parquet     one row per episode (the protocol's columns + point, controller)
    points/<point>/<controller>.json        settings, wall time, solver/filter/shield counts; written last
    robustness.{md,csv,tex}, figures/       summary table and figures (:mod:`exotherm.reports.robustness`)

Resumable: a (point, controller) whose ``.json`` records the same settings is skipped; one that
was interrupted (no ``.json``) is redone.

Each (point, controller) is a :class:`PointJob`; ``--ray`` runs them as Ray tasks through the sweep's
runner (:func:`exotherm.experiments.sweep.ray_driver.run_jobs`: retries of a dead worker, gathered
output where the workers do not share the output folder, progress lines), writing the same files;
the trained runs must be readable by every worker (one machine or a shared filesystem).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import socket
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm.auto import tqdm

from exotherm.evaluation import catalogue as cat
from exotherm.evaluation import perturbations as pert
from exotherm.evaluation import scenarios as sc
from exotherm.evaluation.controllers import FILTER_SUFFIX, SHIELD_SUFFIX, ShieldedPython
from exotherm.evaluation.protocol import episodes_frame, rollout
from exotherm.evaluation.store import parquet_bytes, task_dict
from exotherm.experiments.robustness_spec import RobustnessSpec, load_spec, spec_dict, spec_error
from exotherm.experiments.sweep.ray_driver import run_jobs
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION
from exotherm.rundir import layout
from exotherm.rundir.atomic import atomic_write_bytes, atomic_write_json, check_writable_dir
from exotherm.rundir.layout import read_run
from exotherm.rundir.policy_file import load_jax_policy
from exotherm.safety import DEFAULT_SAFE_SET
from exotherm.task.config import TaskConfig

# ----------------------------------------------------------------------------- controllers


@dataclass(frozen=True)
class SuiteRow:
    """One controller of the table, as data (picklable: it travels to a Ray worker, which builds it).

    ``kind``: ``policy`` (trained runs' JAX policies, seeds stacked), ``jax`` (PI, DP-nominal, JAX
    controllers behind the shield), ``python`` (NMPC, a user's controller, anything behind the predictive
    safety filter, Python controllers behind the shield) or ``plant`` (DP-plant: built for each point's
    plant, not the nominal one); ``specs``: its catalogue entries (:mod:`exotherm.evaluation.catalogue`),
    one per seed of ``seeds`` or, behind the shield, one per stack of seeds.
    """

    name: str
    kind: str
    specs: tuple[cat.ControllerSpec, ...]
    fingerprint: str
    algo: str = ""
    seeds: tuple[int, ...] = (0,)
    runs: tuple[str, ...] = ("",)


#: What the ``DP-plant`` row's key adds: its episodes carry the DP's per-scenario verdict of the point's plant.
VERDICT_SUFFIX = "+verdict"


def _row(spec: cat.ControllerSpec, kind: str, **kw: Any) -> SuiteRow:
    return SuiteRow(spec.name, kind, (spec,), spec.fingerprint, **kw)


def _controllers(spec: RobustnessSpec, runs: list[Path]) -> list[SuiteRow]:
    from exotherm.experiments.evaluate import shield_settings

    out: list[SuiteRow] = []
    by_config: dict[tuple[str, Path], list[tuple[Path, Any, Any]]] = {}
    for r in runs:  # one controller per algorithm and config folder (<config>/<ALGO>/seed-N)
        info = read_run(r)
        by_config.setdefault((info.algo, r.parent), []).append((r, info, load_jax_policy(r)))
    n_configs: dict[str, int] = {}
    for algo, _ in by_config:
        n_configs[algo] = n_configs.get(algo, 0) + 1
    groups = {algo if n_configs[algo] == 1 else f"{algo}@{folder.parent.name}": m
              for (algo, folder), m in by_config.items()}
    for name, members in groups.items():
        members.sort(key=lambda m: m[1].seed)
        algo, paths = members[0][1].algo, tuple(str(m[0]) for m in members)
        out.append(SuiteRow(name, "policy", (cat.Run(name, paths, algo),), ",".join(m[2].fingerprint for m in members),
                            algo=algo, seeds=tuple(m[1].seed for m in members), runs=paths))
    if spec.pi:
        out.append(_row(cat.PI(), "jax"))
    if spec.nmpc:
        out.append(_row(cat.NMPC(), "python"))
    res = spec.dp_grid.resolution()  # one grid for the DP: its rows, the verdict, the filter's and shield's sets
    if spec.dp:
        g = spec.dp_grid
        plant_dp = cat.SolvedDP("DP-plant", g.n_ca, g.dT, g.n_actions)
        out.append(SuiteRow(plant_dp.name, "plant", (plant_dp,), plant_dp.fingerprint + VERDICT_SUFFIX))
        out.append(_row(cat.SolvedDP("DP-nominal", g.n_ca, g.dT, g.n_actions), "jax"))
    own = [cat.parse_controller(t) for t in spec.own]
    out += [_row(o, "python") for o in own]
    singles = {c.name: c for c in (cat.PI(), cat.NMPC(), *own)}
    settings = "" if (spec.safe_set, res) == (DEFAULT_SAFE_SET, DEFAULT_RESOLUTION) else f"|{spec.safe_set}:{res}"
    settings += f":W{spec.window_margin}" if spec.window_margin else ""
    for i, name in enumerate(spec.filter):  # an algorithm of one config, ALGO@CONFIG as in the table, PI, NMPC, own
        wrap = {"resolution": res, "safe_set": spec.safe_set, "window_margin": spec.window_margin}
        if name in groups:
            members = groups[name][:spec.filter_seeds]
            specs = tuple(cat.Filtered(f"{name}{FILTER_SUFFIX}", cat.Run(name, (str(m[0]),), m[1].algo), **wrap)
                          for m in members)
            out.append(SuiteRow(f"{name}{FILTER_SUFFIX}", "python", specs,
                                "filter:" + ",".join(m[2].fingerprint for m in members) + settings,
                                algo=members[0][1].algo, seeds=tuple(m[1].seed for m in members),
                                runs=tuple(str(m[0]) for m in members)))
        elif name in singles:
            out.append(_row(cat.Filtered(inner=singles[name], **wrap), "python"))
        else:
            raise _no_such(f"controllers.filter[{i}]", name, [*groups, *singles])
    for i, name in enumerate(spec.shield):  # the same names; JAX where the inner controller is (seeds stacked)
        wrap = {"resolution": res, "safe_set": spec.safe_set, "window_margin": spec.window_margin, "info": True}
        if name in groups:
            members = groups[name]
            margin, sigmas = shield_settings(members[0][1])  # a shielded run's own shield_cfgs, else the defaults
            algo, pols = members[0][1].algo, [m[2] for m in members]
            parts = [members] if len(members) == 1 or cat.stackable(pols) else [[m] for m in members]
            specs = tuple(cat.Shielded(f"{name}{SHIELD_SUFFIX}", cat.Run(name, tuple(str(m[0]) for m in part), algo),
                                       margin=margin, noise_sigmas=sigmas, **wrap) for part in parts)
            out.append(SuiteRow(f"{name}{SHIELD_SUFFIX}", "jax", specs, "|".join(s.fingerprint for s in specs),
                                algo=algo, seeds=tuple(m[1].seed for m in members),
                                runs=tuple(str(m[0]) for m in members)))
        elif name in singles:
            inner = singles[name]
            out.append(_row(cat.Shielded(inner=inner, **wrap), "jax" if isinstance(inner, cat.PI) else "python"))
        else:
            raise _no_such(f"controllers.shield[{i}]", name, [*groups, *singles])
    return out


def _no_such(field: str, name: str, known: list[str]) -> ValueError:
    """The spec error of a wrapped controller ``name`` that is neither a trained algorithm nor built in."""
    return spec_error(field, f"no trained runs of {name!r} below --runs and no such controller "
                             f"(found: {', '.join(known) or 'none'})")


@functools.lru_cache(maxsize=16)
def build_controllers(c: SuiteRow, model: Any, task: Any) -> list[Any]:
    """The JaxPolicy ("policy") or controllers of ``c``, one per seed, for the nominal (model, task).

    Built once per process (a Ray worker keeps them for its next jobs; the Python controllers'
    solver and filter counts are read as differences).
    """
    missing = [r for r in c.runs if r and not Path(r).is_dir()]
    if missing:
        raise ValueError(f"runs: {missing[0]} is not a folder on {socket.gethostname()} (on Ray, the trained "
                         "runs must lie on a filesystem every worker sees)")
    if c.kind == "policy":
        return c.specs[0].policies()
    return [s.build(model, task) for s in c.specs]


def _counts(ctrls: Any) -> dict:
    """Cumulative solves, solver fallbacks and filter interventions of Python controllers (for the meta)."""
    out: dict[str, int] = {}
    for ctrl in ctrls or ():
        if isinstance(ctrl, ShieldedPython):  # its interventions are in the episodes (shield_counts)
            ctrl = ctrl.policy
        inner = getattr(ctrl, "controller", ctrl)  # a ModelBasedController's solver, or a FilteredController
        rec = getattr(inner, "record", None)
        counts = {}
        if rec is not None and hasattr(rec, "fallback"):
            counts.update(solves=len(rec.fallback), fallbacks=int(sum(rec.fallback)))
        frec = getattr(inner, "frecord", None)
        if frec is not None:
            counts.update(filter_steps=len(frec.intervened), interventions=int(sum(frec.intervened)))
        for k, v in counts.items():
            out[k] = out.get(k, 0) + v
    return out


def shield_counts(df: pd.DataFrame) -> dict:
    """The shield's steps and interventions (steps it lowered the action) over a row's episodes (the meta)."""
    return {"shield_steps": int(df["length"].sum()), "interventions": int(df["interventions"].sum())}


# ----------------------------------------------------------------------------- the command


@dataclass
class RobustnessResult:
    out: Path
    done: int
    skipped: int
    wall_s: float
    files: list[Path]
    failed: dict[str, str] = dataclasses.field(default_factory=dict)  # "<point>/<controller>" -> one-line error

    def summary(self) -> str:
        lines = [f"robustness: {self.done} (point, controller) evaluated, {self.skipped} already done, "
                 f"{len(self.failed)} failed, {self.wall_s:.1f} s\n  output: {self.out}"]
        lines += [f"  FAILED {uid}: {err}" for uid, err in self.failed.items()]
        if self.failed:
            lines.append("  no summary written: run the same command again to redo the failed ones")
        else:
            lines.append("  summary: " + ", ".join(str(p) for p in self.files if p.suffix in (".md", ".png"))[:2000])
        return "\n".join(lines)


def _unit_meta(spec: RobustnessSpec, name: str, plant: pert.Plant, c: SuiteRow) -> dict:
    return {"point": name, "controller": c.name, "fingerprint": c.fingerprint,
            "episodes": spec.episodes_of(c.kind), "eval_seed": spec.eval_seed, "horizon": spec.horizon,
            "model": dataclasses.asdict(plant.model),
            "task": task_dict(plant.task),
            "actuator": None if plant.actuator is None else dataclasses.asdict(plant.actuator)}


def _is_done(meta_path: Path, key: dict) -> bool:
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return False
    return {k: meta.get(k) for k in key} == key


@functools.lru_cache(maxsize=8)
def _scenarios(eval_seed: int, n: int, task: Any) -> Any:
    return sc.make_scenarios(eval_seed, n, task)  # episode i depends only on (eval seed, i): the first n of the set


@dataclass(frozen=True)
class PointJob:
    """One (point, controller) of the suite: its episodes' Parquet and its meta (written last).

    The job interface of the Ray runner (:class:`exotherm.experiments.sweep.ray_driver.Job`); the local
    run calls the same :meth:`run`.  ``model``/``task``: the NOMINAL plant the controllers are built for.
    """

    spec: RobustnessSpec
    point: str
    plant: pert.Plant
    controller: SuiteRow
    model: Any
    task: Any
    num_cpus: float = 1.0
    num_gpus: float | str = 0.0
    compile_cache: bool = True

    @property
    def uid(self) -> str:
        return f"{self.point}/{self.controller.name}"

    def label(self) -> str:
        return f"{self.point} {self.controller.name}"

    def paths(self, root: str | Path) -> tuple[Path, Path]:
        """(``points/<point>/<controller>.parquet``, ``.json``) under ``root``."""
        folder = Path(root) / layout.ROBUSTNESS_POINTS / self.point
        return folder / f"{self.controller.name}.parquet", folder / f"{self.controller.name}.json"

    def key(self) -> dict:
        """What a finished job's ``.json`` records and a rerun compares (the settings, not the times)."""
        return _unit_meta(self.spec, self.point, self.plant, self.controller)

    def finished(self, root: str | Path) -> bool:
        return _is_done(self.paths(root)[1], self.key())

    def run(self, work: Path, report: Any = None) -> None:
        """Roll out the controller on the point's scenarios; write the Parquet, then the meta, under ``work``."""
        from exotherm.experiments.evaluate import rollout_policies

        if report is not None:
            report({"kind": "start", "host": socket.gethostname(), "attempt": 1})
        spec, plant, c = self.spec, self.plant, self.controller
        nominal = self.point == "nominal"
        scen = _scenarios(spec.eval_seed, spec.episodes_of(c.kind), plant.task)
        t0 = time.perf_counter()
        ptask = sc.eval_task(plant.task, spec.horizon)
        margins = None  # DP-plant's per-scenario verdict of this point's plant
        if c.kind == "plant":  # DP-plant is solved for this point's plant, and its tables give the verdict
            from exotherm.evaluation.avoidable import tables_margins
            from exotherm.oracle.tables import build_tables

            tables = build_tables(plant.model, ptask, c.specs[0].resolution())
            built = [c.specs[0].build(plant.model, ptask, tables=tables)]
            margins = tables_margins(tables, scen)
        else:  # every other controller is built for the nominal one
            built = build_controllers(c, self.model, self.task)
        before = _counts(built) if c.kind == "python" else {}
        if c.kind == "policy":
            per_seed = rollout_policies(c.algo, built, scen, plant.model, ptask, actuator=plant.actuator,
                                        plant_as_data=not nominal)
        else:
            per_seed = []
            for x in built:  # a JAX controller behind the shield may hold stacked seeds
                rows = rollout(x, scen, plant.model, ptask, actuator=plant.actuator, plant_as_data=not nominal)
                n = getattr(x, "n_seeds", None)
                per_seed += [rows] if n is None else [{k: v[j] for k, v in rows.items()} for j in range(n)]
        frames = [episodes_frame(rows, scen, ptask, c.name, seed, Path(run).name if run else "")
                  for rows, seed, run in zip(per_seed, c.seeds, c.runs, strict=True)]
        df = pd.concat(frames, ignore_index=True)
        df.insert(0, "point", self.point)
        df.insert(1, "controller", c.name)
        if margins is not None:
            from exotherm.evaluation.avoidable import avoidable_columns

            for k, v in avoidable_columns(df["hard_violations"].to_numpy(), margins).items():
                df[k] = v
        parquet, meta = self.paths(work)
        atomic_write_bytes(parquet, parquet_bytes(df))
        counts = {k: v - before.get(k, 0) for k, v in _counts(built).items()} if c.kind == "python" else {}
        if c.name.endswith(SHIELD_SUFFIX):
            counts.update(shield_counts(df))
        atomic_write_json(meta, {**self.key(), "wall_s": time.perf_counter() - t0, "seeds": list(c.seeds),
                                 "runs": list(c.runs), "plant_as_data": not nominal, **counts})

    def files(self, work: Path) -> dict[str, bytes]:
        return {p.relative_to(work).as_posix(): p.read_bytes() for p in self.paths(work)}

    def done_text(self, root: str | Path) -> str:
        return ""


def run_robustness(spec: RobustnessSpec | str | Path | Mapping, runs: Sequence[str | Path] = (),
                   out: str | Path | None = None, episodes: int | None = None, progress: bool = True,
                   write_summary: bool = True, only: Sequence[str] | None = None, ray: bool = False,
                   address: str | None = None, num_cpus: int | None = None, storage: str = "auto",
                   max_retries: int = 3, niceness: int | None = None) -> RobustnessResult:
    """Evaluate every controller at every point of ``spec`` (resumable); write the summary and figures.

    ``only``: evaluate just these controllers (names as in the table, e.g. ``NMPC``, ``PPOLag+filter``),
    so that several processes can share the (point, controller) units of one output folder; such a
    run writes no summary (a last run without ``only`` does, everything else skipped).

    ``ray``: run the (point, controller) jobs as Ray tasks through the sweep's runner
    (:func:`exotherm.experiments.sweep.ray_driver.run_jobs`: ``address``, ``num_cpus``, ``storage``,
    ``max_retries``, ``niceness`` as ``exotherm sweep``); the same files as the local run.  A job that
    fails is reported in ``failed`` (the others go on) and no summary is written.
    """
    t_start = time.perf_counter()
    spec = spec if isinstance(spec, RobustnessSpec) else load_spec(spec)
    if episodes is not None:
        spec = dataclasses.replace(spec, episodes=sc.check_episodes(episodes))
    if not ray and (address is not None or num_cpus is not None):
        raise ValueError("address and num_cpus are Ray options: give ray=True as well")
    run_dirs: list[Path] = []
    singles = {cat.PI().name, cat.NMPC().name, *(cat.parse_controller(t).name for t in spec.own)}
    needs_runs = spec.runs or any(name not in singles for name in (*spec.filter, *spec.shield))  # a wrapped algorithm
    if needs_runs:
        if not runs:
            raise ValueError("runs: give the folder of the trained runs (or set controllers.runs: false)")
        run_dirs = layout.find_run_dirs(runs)
    if run_dirs:
        infos = [layout.read_run(r) for r in run_dirs]
        model, task = infos[0].model, sc.eval_task(infos[0].task, spec.horizon)
        for info in infos[1:]:
            if (info.model, sc.eval_task(info.task, spec.horizon)) != (model, task):
                raise ValueError(f"runs: {info.path} was trained on another task or reactor than {infos[0].path}; "
                                 "the suite perturbs one nominal plant (give runs of one study)")
    else:
        model, task = CSTRParams(), sc.eval_task(TaskConfig(), spec.horizon)
    points = spec.points(task)
    if out is None:
        if not runs:
            raise ValueError("out: give an output folder (there are no runs to put it beside)")
        first = Path(runs[0])
        out = (first.parent if layout.is_run_dir(first) else first) / layout.ROBUSTNESS_DIR
    out = check_writable_dir(out, "--out")
    ctrls = _controllers(spec, run_dirs)
    if not spec.runs:
        ctrls = [c for c in ctrls if c.kind != "policy"]
    if not ctrls:
        raise ValueError("robustness spec: controllers: nothing to evaluate (no runs, pi and nmpc false, no own)")
    sc.check_eval_seed(spec.eval_seed)
    all_names = list(dict.fromkeys(c.name for c in ctrls))
    if only:
        unknown = [n for n in only if n not in all_names]
        if unknown:
            raise ValueError(f"only: no controller {unknown[0]!r} in this spec; its controllers are "
                             f"{', '.join(all_names)}")
    plants = {p: pert.plant(p, model, task) for p in points}
    # points with the same plant are one unit, named after the first of them (points[0] is the nominal one):
    # UA = 0 %, noise x 1, ... IS the nominal point; a grid cell on a line's value IS that line's point
    first: dict[pert.Plant, str] = {}
    for p in points:
        first.setdefault(plants[p], pert.point_name(p))
    names = {p: first[plants[p]] for p in points}
    units = {names[p]: plants[p] for p in points}
    atomic_write_json(out / layout.ROBUSTNESS_PLAN, {
        "spec": spec_dict(spec), "nominal": {"model": dataclasses.asdict(model), "task": task_dict(task)},
        "points": [{"name": names[p], "axes": [[k, v] for k, v in p]} for p in points],
        "controllers": all_names, "runs": [str(r) for r in run_dirs]})
    if only:
        ctrls = [c for c in ctrls if c.name in only]
    # the DP's state has no actuator: at an actuator point there is no DP of the plant to solve
    jobs = [PointJob(spec, name, plant, c, model, task) for name, plant in units.items() for c in ctrls
            if not (c.kind == "plant" and plant.actuator is not None)]
    done = skipped = 0
    failed: dict[str, str] = {}
    if ray:
        ran = run_jobs(jobs, out, address=address, num_cpus=num_cpus, storage=storage, max_retries=max_retries,
                       progress=progress, niceness=niceness, desc="robustness")
        done, skipped, failed = len(ran.completed), len(ran.skipped), dict(ran.failed)
    else:
        bar = tqdm(total=len(jobs), desc="robustness", unit="unit", disable=not progress)
        for job in jobs:
            bar.set_postfix_str(job.label())
            if job.finished(out):
                skipped += 1
            else:
                job.run(out)
                done += 1
            bar.update(1)
        bar.close()
    files: list[Path] = []
    if write_summary and not only and not failed:  # processes sharing a folder: the final pass's (no --only)
        from exotherm.reports.robustness import write_robustness

        files = write_robustness(out, out)
    return RobustnessResult(out=out, done=done, skipped=skipped, wall_s=time.perf_counter() - t_start, files=files,
                            failed=failed)
