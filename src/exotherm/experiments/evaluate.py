"""``exotherm evaluate``: the paper's evaluation protocol (Section 2.6.6) over run folders.

    exotherm evaluate runs/ --episodes 100 --eval-seed 1234

Every run folder below the paths (:func:`exotherm.rundir.layout.find_run_dirs`) is evaluated on
ONE common scenario set (:mod:`exotherm.evaluation.scenarios`) with its deterministic policy
(:func:`exotherm.rundir.policy_file.load_jax_policy`); the policies of the seeds of one
algorithm are stacked and rolled out together (:mod:`exotherm.evaluation.protocol`).  The PI
baseline (:class:`exotherm.evaluation.catalogue.PI`) is evaluated on the same
scenarios and written to ``<out>/PI-baseline/eval/``.  Results go to ``<run>/eval/``
(:mod:`exotherm.evaluation.store`, all writes atomic):

``episodes.parquet``     one row per episode: scenario and metrics (``METRIC_COLUMNS``)
``trajectories.parquet`` one row per episode and step 0..H (C_A, T, T_c, action, reward, cost)
``meta.json``            eval seed, episode count, task, policy fingerprint, wall time, versions

With ``--filter`` every algorithm's first ``--filter-seeds`` seeds (their NumPy policies),
the PI baseline and (with ``--nmpc``) the NMPC are evaluated again behind the predictive safety
filter on the same scenarios, as rows ``<ALGO>+filter`` (``<out>/<ALGO>+filter/seed-<s>/eval/``),
``PI+filter`` and ``NMPC+filter``, with the filter's statistics per episode and, in every episode
table this call writes, whether the scenario could be saved at all (``docs/control.md``).

See ``docs/evaluation.md``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm.auto import tqdm

from exotherm.evaluation import catalogue as cat
from exotherm.evaluation.avoidable import avoidable_columns, scenario_margins
from exotherm.evaluation.controllers import BASELINE_ALGO, DP_ALGOS, FILTER_SUFFIX, SHIELD_SUFFIX
from exotherm.evaluation.protocol import check_workers, rollout
from exotherm.evaluation.scenarios import (
    DEFAULT_EPISODES,
    DEFAULT_EVAL_SEED,
    DEFAULT_HORIZON,
    check_episodes,
    check_eval_seed,
    eval_task,
    make_scenarios,
)
from exotherm.evaluation.store import read_episodes, write_eval
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION
from exotherm.reports.study import sort_algos
from exotherm.runconfig import ShieldCfgs
from exotherm.rundir import layout
from exotherm.rundir.atomic import check_writable_dir
from exotherm.rundir.layout import RunInfo, find_run_dirs, read_eval_meta, read_run
from exotherm.rundir.oracle_file import load_policy
from exotherm.rundir.policy_file import JaxPolicy, load_jax_policy
from exotherm.safety import DEFAULT_SAFE_SET, FILTER_HORIZON, check_filter_horizon, check_safe_set, check_window_margin
from exotherm.safety.sets import check_filter_boundary, resolve_safe_set
from exotherm.task.config import TaskConfig

# ----------------------------------------------------------------------------- the command


@dataclass
class EvalSummary:
    runs: list[Path]
    skipped: list[Path]
    baseline: list[Path]
    wall_s: dict[str, float]  # per algorithm (and baseline): rollout + writing
    episodes: pd.DataFrame
    unfinished: list[Path] = field(default_factory=list)  # training not finished (no done.json)
    filtered: list[Path] = field(default_factory=list)  # evaluations behind the safety filter written

    def summary(self) -> str:
        lines = [f"evaluated {len(self.runs)} run(s), skipped {len(self.skipped)} already evaluated"]
        if not self.episodes.empty:
            g = dict(list(self.episodes.groupby("algo", sort=False)))
            for algo in sort_algos(g):
                df = g[algo]
                lines.append(f"  {algo:10s} seeds {df.seed.nunique():2d} x {df.episode.nunique()} episodes: "
                             f"median return {df['return'].median():10.1f}  median cost {df.cost.median():8.1f}  "
                             f"violations {df.violations.mean():6.2f}  |dTc| {df.mean_abs_dTc.mean():6.2f} K"
                             + _filter_line(df))
        for k, v in self.wall_s.items():
            lines.append(f"  wall time {k}: {v:.2f} s")
        for b in self.baseline:
            lines.append(f"  baseline: {b}")
        for b in self.filtered:
            lines.append(f"  behind the safety filter: {b}")
        if self.unfinished:
            lines.append(f"  note: {len(self.unfinished)} run(s) had not finished training (no done.json; their "
                         f"latest checkpoint was evaluated): {', '.join(str(r) for r in self.unfinished)}")
        return "\n".join(lines)


def _filter_line(df: pd.DataFrame) -> str:
    """The filter's statistics and the avoidable T_hard steps of one algorithm's episodes, where recorded."""
    out = ""
    if "interventions" in df and df["interventions"].notna().all():
        out += (f"  interventions/episode {df.interventions.mean():6.1f}  mean |da| {df.mean_abs_delta.mean():.3f}"
                f"  solver failures {int(df.solver_failures.sum())}")
    if "avoidable_hard_violations" in df and df["avoidable_hard_violations"].notna().all():
        bad = df.avoidable_hard_violations > 0
        out += f"  avoidable T_hard steps {int(df.avoidable_hard_violations.sum())} in {int(bad.sum())} episode(s)"
    return out


def _group_key(info: RunInfo, pol: JaxPolicy) -> Any:
    return (info.algo, info.model, eval_task(info.task), pol.stack_key if pol.stack_key is not None else id(pol))


def rollout_policies(algo: str, policies: Sequence[JaxPolicy], scen: Any, model: CSTRParams, task: TaskConfig,
                     **plant: Any) -> list[dict]:
    """The rows of each policy of one group (one algorithm and config) on ``scen``: the seeds stacked
    and rolled out together where their networks allow it.  ``plant``: :func:`rollout`'s actuator and
    plant_as_data (the robustness suite's perturbed plant)."""
    if cat.stackable(policies):
        rows = rollout(cat.policy_controller(algo, policies), scen, model, task, **plant)
        return [{k: v[j] for k, v in rows.items()} for j in range(len(policies))]
    return [rollout(cat.policy_controller(algo, [p]), scen, model, task, **plant) for p in policies]


def _fresh(folder: str | Path, policy_id: str, episodes: int, eval_seed: int, horizon: int) -> bool:
    """Whether ``<folder>/eval/`` holds an evaluation of ``policy_id`` with these settings."""
    meta = read_eval_meta(folder)
    return meta is not None and (meta.get("eval_seed"), meta.get("episodes"), meta.get("horizon"),
                                 meta.get("policy")) == (eval_seed, episodes, horizon, policy_id)


def evaluate_controller(folder: str | Path, controller: Any, model: CSTRParams, task: TaskConfig,
                        episodes: int = DEFAULT_EPISODES, eval_seed: int = DEFAULT_EVAL_SEED,
                        horizon: int = DEFAULT_HORIZON, meta_extra: dict | None = None, workers: int = 1,
                        progress: bool = False, columns: Callable[[pd.DataFrame], dict] | None = None
                        ) -> pd.DataFrame:
    """Any controller (JAX or Python object, see :mod:`exotherm.evaluation.controllers`) on the
    protocol's scenarios, written to ``<folder>/eval/`` as its algorithm ``controller.name``; its episodes.

    A controller evaluated this way has no training runs: the reports show it as they show the PI
    baseline (one point value over its episodes), paired episode by episode with every run of the
    same eval seed.  ``workers``/``progress``: of a Python controller's rollout; ``columns``: extra
    per-episode columns (:func:`~exotherm.evaluation.store.write_eval`).
    """
    episodes, eval_seed = check_episodes(episodes), check_eval_seed(eval_seed)
    task = eval_task(task, horizon)
    scen = make_scenarios(eval_seed, episodes, task)
    t0 = time.perf_counter()
    rows = rollout(controller, scen, model, task, workers, progress)
    meta = {"policy": type(controller).__name__, "kind": "baseline", "rollout_wall_s": time.perf_counter() - t0,
            "workers": workers, **(meta_extra or {})}
    return write_eval(Path(folder), rows, scen, task, model, controller.name, 0, meta, columns)


def evaluate_baseline(folder: Path, model: CSTRParams, task: TaskConfig, episodes: int, eval_seed: int,
                      horizon: int, meta_extra: dict | None = None,
                      columns: Callable[[pd.DataFrame], dict] | None = None) -> pd.DataFrame:
    """The PI baseline on the protocol's scenarios, written to ``<folder>/eval/``; its episodes."""
    spec = cat.PI()
    return evaluate_controller(folder, spec.build(model, eval_task(task, horizon)), model, task, episodes,
                               eval_seed, horizon, {"policy": spec.fingerprint, **(meta_extra or {})},
                               columns=columns)


def dp_policies(oracle: str | Path, model: CSTRParams | None = None, task: TaskConfig | None = None) -> dict[str, Any]:
    """The DP controllers of an eval-mode ``exotherm oracle`` folder (checked against (model, task) if given)."""
    out = {}
    for algo, (name, _) in DP_ALGOS.items():
        pol = load_policy(oracle, name)
        if pol.task.mode != "eval":
            raise ValueError(f"oracle {oracle}: solved in {pol.task.mode} mode; the protocol evaluates in eval "
                             f"mode (exotherm oracle --mode eval)")
        if task is not None:
            diff = [f.name for f in dataclasses.fields(task) if getattr(task, f.name) != getattr(pol.task, f.name)
                    and f.name not in ("obs_noise_std", "observe_previous_action", "observe_time")]
            if diff or pol.model != model:
                raise ValueError(f"oracle {oracle}: solved for another task or model than the runs' "
                                 f"(differs in {', '.join(diff) or 'the model'})")
        out[algo] = pol
    return out


def oracle_evaluated(oracle: str | Path, out: str | Path, episodes: int, eval_seed: int, horizon: int) -> bool:
    """Whether every DP controller of ``oracle`` was evaluated into ``out`` with these settings."""
    return all(_fresh(Path(out) / spec.name, spec.fingerprint, episodes, eval_seed, horizon)
               for spec in cat.dp_specs(oracle))


def evaluate_oracle(oracle: str | Path, out: str | Path, episodes: int = DEFAULT_EPISODES,
                    eval_seed: int = DEFAULT_EVAL_SEED, horizon: int = DEFAULT_HORIZON, progress: bool = True,
                    policies: dict[str, Any] | None = None) -> list[pd.DataFrame]:
    """The DP controllers of an eval-mode oracle folder on the protocol's scenarios, into ``<out>/DP-*/eval``."""
    policies = policies if policies is not None else dp_policies(oracle)
    check_writable_dir(out, "--out")
    frames = []
    for algo, pol in tqdm(policies.items(), desc="evaluate DP", unit="policy", disable=not progress):
        spec = cat.DP(algo, str(oracle))
        ctrl = spec.build(policy=pol)
        frames.append(evaluate_controller(Path(out) / algo, ctrl, pol.model, pol.task, episodes, eval_seed, horizon,
                                          {"policy": spec.fingerprint, "kind": "oracle",
                                           "observes": ctrl.observes}))
    return frames


def evaluate_nmpc(out: str | Path, model: CSTRParams, task: TaskConfig, episodes: int = DEFAULT_EPISODES,
                  eval_seed: int = DEFAULT_EVAL_SEED, horizon: int = DEFAULT_HORIZON, workers: int = 1,
                  progress: bool = False, columns: Callable[[pd.DataFrame], dict] | None = None
                  ) -> list[pd.DataFrame]:
    """The NMPC (noisy measurement) and its oracle variant on the protocol's scenarios, ``<out>/NMPC*/eval``."""
    check_writable_dir(out, "--out")
    task = eval_task(task, horizon)
    frames = []
    for spec in cat.nmpc_specs():
        frames.append(evaluate_controller(Path(out) / spec.name, spec.build(model, task), model, task, episodes,
                                          eval_seed, horizon, {"policy": spec.fingerprint, "kind": "baseline",
                                                               "observes": spec.observes},
                                          workers, progress, columns))
    return frames


# ----------------------------------------------------------------------------- behind the safety filter


def check_filter_seeds(n: Any) -> int | None:
    if n is None:
        return None
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"filter_seeds must be a positive integer (seeds per algorithm to filter), got {n!r}")
    return n


def avoidable_fn(model: CSTRParams, task: TaskConfig, episodes: int, eval_seed: int, horizon: int,
                 resolution: Any) -> Callable[[pd.DataFrame], dict]:
    """The per-episode avoidable-violation columns of the protocol's scenarios (DP: which ones can be saved)."""
    task = eval_task(task, horizon)
    margins = scenario_margins(make_scenarios(eval_seed, episodes, task), model, task, resolution)
    return lambda eps: avoidable_columns(eps["hard_violations"].to_numpy(), margins)


def evaluate_filtered(out: Path, runs: list[Path], infos: list[RunInfo], policies: list[JaxPolicy],
                      groups: dict[Any, list[int]], *, episodes: int, eval_seed: int, horizon: int,
                      filter_seeds: int | None, boundary: str, resolution: Any, baseline: bool, nmpc: bool,
                      workers: int, force: bool, progress: bool, columns: Callable[[Any, Any], Callable],
                      safe_set: str | None = None, filter_horizon: int = FILTER_HORIZON, window_margin: int = 0,
                      noise_sigmas: float = 0.0) -> tuple[list[pd.DataFrame], list[Path], list[Path], dict[str, float]]:
    """The trained policies (first ``filter_seeds`` seeds per algorithm), the PI baseline and the NMPC
    behind the predictive safety filter: (episode frames, folders written, folders skipped, wall s per row)."""
    safe_set = resolve_safe_set(boundary, safe_set)
    wrap = {"boundary": boundary, "resolution": resolution, "safe_set": safe_set, "horizon": filter_horizon,
            "window_margin": window_margin, "noise_sigmas": noise_sigmas}
    jobs: list[tuple[Path, int, cat.Filtered, CSTRParams, TaskConfig, dict]] = []  # folder, seed, spec, ...
    for idx in groups.values():
        for i in sorted(idx, key=lambda j: infos[j].seed)[:filter_seeds]:
            info = infos[i]
            spec = cat.Filtered(inner=cat.Run(info.algo, (str(runs[i]),), info.algo), **wrap)
            jobs.append((layout.run_path(out, spec.name, info.seed), info.seed, spec,
                         info.model, eval_task(info.task, horizon),
                         {"kind": "filtered", "run": str(runs[i]),
                          "policy_epoch": policies[i].epoch, "training_finished": layout.training_finished(runs[i])}))
    model0, task0 = infos[0].model, eval_task(infos[0].task, horizon)
    if baseline:
        jobs.append((out / (BASELINE_ALGO + FILTER_SUFFIX), 0, cat.Filtered(inner=cat.PI(), **wrap), model0, task0,
                     {"kind": "baseline"}))
    if nmpc:
        jobs.append((out / ("NMPC" + FILTER_SUFFIX), 0, cat.Filtered(inner=cat.NMPC(), **wrap), model0, task0,
                     {"kind": "baseline"}))
    frames, written, skipped, wall = [], [], [], {}
    for folder, seed, spec, model, task, meta in jobs:
        pid, name = spec.fingerprint, spec.name
        if not force and _fresh(folder, pid, episodes, eval_seed, horizon):
            skipped.append(folder)
            frames.append(read_episodes(folder))
            continue
        t0 = time.perf_counter()
        scen = make_scenarios(eval_seed, episodes, task)
        rows = rollout(spec.build(model, task), scen, model, task, workers, progress)
        t_roll = time.perf_counter() - t0
        frames.append(write_eval(folder, rows, scen, task, model, name, seed,
                                 {**meta, "policy": pid, "filter_boundary": boundary, "safe_set": safe_set,
                                  "filter_horizon": filter_horizon, "window_margin": window_margin,
                                  "filter_noise_sigmas": noise_sigmas,
                                  "rollout_wall_s": t_roll,
                                  "workers": workers}, columns(model, task)))
        written.append(folder)
        wall[name] = wall.get(name, 0.0) + time.perf_counter() - t0
    return frames, written, skipped, wall


def evaluate_runs(paths: Sequence[str | Path], episodes: int = DEFAULT_EPISODES, eval_seed: int = DEFAULT_EVAL_SEED,
                  out: str | Path | None = None, horizon: int = DEFAULT_HORIZON, force: bool = False,
                  baseline: bool = True, progress: bool = True,
                  policy_loader: Callable[[Path], JaxPolicy] = load_jax_policy,
                  oracle: str | Path | None = None, nmpc: bool = False, shield: bool = False,
                  safety_filter: bool = False, filter_seeds: int | None = None, filter_boundary: str = "dp",
                  filter_resolution: Any = None, workers: int = 1, safe_set: str | None = None,
                  filter_horizon: int = FILTER_HORIZON, window_margin: int = 0,
                  filter_noise_sigmas: float = 0.0) -> EvalSummary:
    """Evaluate every run folder below ``paths`` (and the PI baseline) on one scenario set.

    All input is checked before anything is written.  Runs already evaluated with the same
    eval seed, episode count, horizon and policy are skipped unless ``force``.  ``oracle``: an
    eval-mode ``exotherm oracle`` folder whose DP policies are evaluated too (``<out>/DP-*/``).
    ``shield``: every run's policy is also evaluated behind the JAX shield (``<run>/shield/eval/``,
    algorithm ``<ALGO>+shield``; the margin of the run's ``shield_cfgs``, the table of ``safe_set``), never skipped.
    ``safety_filter``: also the first ``filter_seeds`` seeds of every algorithm (all if None), the
    PI baseline and (with ``nmpc``) the NMPC behind the predictive safety filter on the
    ``filter_boundary`` set (``"dp"``: the DP's sets on ``filter_resolution``, default the oracle's grid;
    ``"simulated"``), rows ``<ALGO>+filter``.  With either, every episode table written gets the
    avoidable-violation columns.  ``safe_set``: the DP's ``"windowed"`` S_t (default on ``"dp"``: the
    filter and the shield count the episode's steps) or the time-blind ``"robust"`` set.  ``filter_horizon``: the
    filter's N (steps; docs/control.md, "Filter speed").  ``window_margin``: steps the filter's and the shield's
    window-aware set widens the task's disturbance window by on each side (docs/control.md).
    ``filter_noise_sigmas``: the filter plans from that corner of the measurement box.  ``workers``:
    processes for the Python controllers' rollouts.
    """
    episodes, eval_seed = check_episodes(episodes), check_eval_seed(eval_seed)
    workers = check_workers(workers)
    if safety_filter:
        filter_seeds, filter_boundary = check_filter_seeds(filter_seeds), check_filter_boundary(filter_boundary)
        check_filter_horizon(filter_horizon)
        cat.Filtered(noise_sigmas=filter_noise_sigmas)  # its check, before anything is written
    elif safe_set is not None:
        check_safe_set(safe_set)
    check_window_margin(window_margin, resolve_safe_set(filter_boundary, safe_set) if safety_filter
                        else safe_set or DEFAULT_SAFE_SET)
    if window_margin and not (safety_filter or shield):
        raise ValueError("window_margin widens the window of the filter's or the shield's set: "
                         "give --filter or --shield")
    filter_resolution = DEFAULT_RESOLUTION if filter_resolution is None else filter_resolution
    if not paths:
        raise ValueError("give at least one run folder or folder of run folders")
    runs = find_run_dirs(paths)
    if out is None:  # beside the runs: the folder given, or above it when it is a run folder itself
        first = Path(paths[0])
        out = first.parent if layout.is_run_dir(first) else first
    out = Path(out)
    if baseline:  # every place this call writes to is checked before the first rollout
        check_writable_dir(out, "--out")
    infos = [read_run(r) for r in runs]
    policies = [policy_loader(r) for r in runs]
    dp = {} if oracle is None else dp_policies(oracle, infos[0].model, eval_task(infos[0].task, horizon))
    if dp or nmpc or safety_filter:
        check_writable_dir(out, "--out")
    fresh = []
    for run, pol in zip(runs, policies, strict=True):
        fresh.append(not force and _fresh(run, pol.fingerprint, episodes, eval_seed, horizon))
        if not fresh[-1]:
            check_writable_dir(run / layout.EVAL_DIR, "run folder")
    for run, info, pol in zip(runs, infos, policies, strict=True):
        if pol.obs_dim is not None and pol.obs_dim != info.task.obs_dim:
            raise ValueError(f"{run}: the policy takes {pol.obs_dim} observation entries but the run's task "
                             f"gives {info.task.obs_dim} (observe_previous_action={info.task.observe_previous_action}, "
                             f"observe_time={info.task.observe_time})")
    groups: dict[Any, list[int]] = {}
    for i, (info, pol) in enumerate(zip(infos, policies, strict=True)):
        groups.setdefault(_group_key(info, pol), []).append(i)

    avoid: dict[Any, Callable] = {}

    def columns(model: CSTRParams, task: TaskConfig) -> Callable[[pd.DataFrame], dict] | None:
        """The avoidable-violation columns (with --filter or --shield), one DP pass per (model, task)."""
        if not (safety_filter or shield):
            return None
        if (model, task) not in avoid:
            bar.set_postfix_str("which scenarios can be saved (DP)")
            avoid[model, task] = avoidable_fn(model, task, episodes, eval_seed, horizon, filter_resolution)
        return avoid[model, task]

    summary = EvalSummary(runs=[], skipped=[], baseline=[], wall_s={}, episodes=pd.DataFrame(),
                          unfinished=[r for r in runs if layout.training_finished(r) is False])
    frames: list[pd.DataFrame] = []
    n_filtered = sum(min(len(v), filter_seeds or len(v)) for v in groups.values()) + baseline + nmpc
    bar = tqdm(total=len(runs) + (1 if baseline else 0) + len(dp) + (n_filtered if safety_filter else 0),
               desc="evaluate", unit="run", disable=not progress)
    for key, idx in groups.items():
        info0 = infos[idx[0]]
        task = eval_task(info0.task, horizon)
        todo = []
        for i in idx:
            if fresh[i]:
                summary.skipped.append(runs[i])
                frames.append(read_episodes(runs[i]))
                bar.update(1)
            else:
                todo.append(i)
        if not todo:
            continue
        bar.set_postfix_str(f"{info0.algo} x {len(todo)} seed(s)")
        t0 = time.perf_counter()
        scen = make_scenarios(eval_seed, episodes, task)
        per_seed = rollout_policies(info0.algo, [policies[i] for i in todo], scen, info0.model, task)
        t_roll = time.perf_counter() - t0
        for j, i in enumerate(todo):
            frames.append(write_eval(runs[i], per_seed[j], scen, task, infos[i].model, infos[i].algo, infos[i].seed,
                                     {"policy": policies[i].fingerprint, "run": str(runs[i]),
                                      "policy_epoch": policies[i].epoch,
                                      "training_finished": layout.training_finished(runs[i]),
                                      "rollout_wall_s_group": t_roll, "group_seeds": len(todo)},
                                     columns(infos[i].model, task)))
            summary.runs.append(runs[i])
            bar.update(1)
        summary.wall_s[info0.algo] = summary.wall_s.get(info0.algo, 0.0) + time.perf_counter() - t0
    if shield:
        for idx in groups.values():
            bar.set_postfix_str(f"{infos[idx[0]].algo}{SHIELD_SUFFIX}")
            frames += _evaluate_shielded([runs[i] for i in idx], [infos[i] for i in idx], [policies[i] for i in idx],
                                         episodes, eval_seed, horizon, summary, progress,
                                         safe_set=safe_set or DEFAULT_SAFE_SET, window_margin=window_margin,
                                         columns=columns(infos[idx[0]].model, eval_task(infos[idx[0]].task, horizon)))
    if baseline:
        envs: list[tuple[CSTRParams, TaskConfig]] = []
        for info in infos:
            env = (info.model, eval_task(info.task, horizon))
            if env not in envs:
                envs.append(env)
        for j, (model, task) in enumerate(envs):
            bar.set_postfix_str("PI baseline")
            t0 = time.perf_counter()
            folder = out / (layout.BASELINE_DIR if j == 0 else f"{layout.BASELINE_DIR}-{j + 1}")
            frames.append(evaluate_baseline(folder, model, task, episodes, eval_seed, horizon,
                                            columns=columns(model, task)))
            summary.baseline.append(folder)
            summary.wall_s[BASELINE_ALGO] = summary.wall_s.get(BASELINE_ALGO, 0.0) + time.perf_counter() - t0
        bar.update(1)
    if nmpc:
        bar.set_postfix_str("NMPC")
        t0 = time.perf_counter()
        frames += evaluate_nmpc(out, infos[0].model, infos[0].task, episodes, eval_seed, horizon, workers, progress,
                                columns(infos[0].model, eval_task(infos[0].task, horizon)))
        summary.wall_s["NMPC"] = time.perf_counter() - t0
    if dp:
        bar.set_postfix_str("DP policies")
        t0 = time.perf_counter()
        frames += evaluate_oracle(oracle, out, episodes, eval_seed, horizon, progress=False, policies=dp)
        summary.baseline += [out / algo for algo in dp]
        summary.wall_s["DP"] = time.perf_counter() - t0
        bar.update(len(dp))
    if safety_filter:
        bar.set_postfix_str("behind the safety filter")
        fr, written, skipped, wall = evaluate_filtered(
            out, runs, infos, policies, groups, episodes=episodes, eval_seed=eval_seed, horizon=horizon,
            filter_seeds=filter_seeds, boundary=filter_boundary, resolution=filter_resolution, baseline=baseline,
            nmpc=nmpc, workers=workers, force=force, progress=progress, columns=columns, safe_set=safe_set,
            filter_horizon=filter_horizon, window_margin=window_margin, noise_sigmas=filter_noise_sigmas)
        frames += fr
        summary.filtered += written
        summary.skipped += skipped
        summary.wall_s.update(wall)
        bar.update(len(fr))
    bar.close()
    summary.episodes = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    return summary


def shield_settings(info: RunInfo) -> tuple[float, float]:
    """(margin [K], noise sigmas) of a run's ``shield_cfgs`` (the defaults for a run trained without a shield)."""
    cfg, default = info.config.get("shield_cfgs") or {}, ShieldCfgs()
    return float(cfg.get("margin", default.margin)), float(cfg.get("noise_sigmas", default.noise_sigmas))


def _evaluate_shielded(runs: list[Path], infos: list[RunInfo], policies: list[JaxPolicy], episodes: int,
                       eval_seed: int, horizon: int, summary: EvalSummary, progress: bool,
                       safe_set: str = "windowed", columns: Callable[[pd.DataFrame], dict] | None = None,
                       window_margin: int = 0) -> list[pd.DataFrame]:
    """One group's policies (stacked where they can be) behind the shield of ``safe_set``, into
    ``<run>/shield/eval/``; ``columns``: extra per-episode columns (the avoidable violations)."""
    t0 = time.perf_counter()
    info0 = infos[0]
    task = eval_task(info0.task, horizon)
    scen = make_scenarios(eval_seed, episodes, task)
    frames = []
    by_setting: dict[tuple[float, float], list[int]] = {}
    for j, info in enumerate(infos):
        by_setting.setdefault(shield_settings(info), []).append(j)
    for (margin, sigmas), js in by_setting.items():
        spec = cat.Shielded(inner=cat.Run(info0.algo, tuple(str(runs[j]) for j in js), info0.algo), margin=margin,
                            noise_sigmas=sigmas, safe_set=safe_set, progress=progress,
                            window_margin=window_margin)  # the shield built once per process
        group = [policies[j] for j in js]
        if cat.stackable(group):
            rows = rollout(spec.build(info0.model, task, inner=cat.policy_controller(info0.algo, group)), scen,
                           info0.model, task)
            per_seed = [{k: v[n] for k, v in rows.items()} for n in range(len(js))]
        else:
            per_seed = [rollout(spec.build(infos[j].model, task, inner=cat.policy_controller(info0.algo, [p])),
                                scen, infos[j].model, task) for j, p in zip(js, group, strict=True)]
        for n, j in enumerate(js):
            frames.append(write_eval(runs[j] / layout.SHIELD_DIR, per_seed[n], scen, task, infos[j].model,
                                     infos[j].algo + SHIELD_SUFFIX, infos[j].seed,
                                     {"policy": policies[j].fingerprint, "run": str(runs[j]), "shield_margin": margin,
                                      "shield_noise_sigmas": sigmas, "shield_safe_set": safe_set,
                                      "policy_epoch": policies[j].epoch}, columns))
    name = info0.algo + SHIELD_SUFFIX
    summary.wall_s[name] = summary.wall_s.get(name, 0.0) + time.perf_counter() - t0
    return frames
