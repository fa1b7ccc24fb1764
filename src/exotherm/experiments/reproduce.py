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

Presets are data (:class:`Preset`, :data:`PRESETS`); ``--set FIELD=VALUE`` overrides a preset
field (``--set steps_per_epoch=1000``, ``--set episodes=20``) and ``--set SECTION.KEY=VALUE`` a
config key of every algorithm that has it (``--set algo_cfgs.update_iters=10``,
``--set cost_limit=40``); ``--algos``, ``--seeds`` and ``--total-steps`` are shorthands.
Everything is validated before anything is written.  A reproduction folder holds one
preset: rerunning into it with a different resolved preset is an error (use another
``--out``).

Only the standard library is imported at module level (the CLI builds its parser from here).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exotherm.algos import registry
from exotherm.runconfig import COST_LIMIT_ALIAS, parse_sets
from exotherm.rundir.layout import REPORT_DIR, REPRODUCE_FILE, RUNS_DIR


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
    steps_per_epoch: int | None = None  # None: the configs' (Table 3: 5000)
    save_model_freq: int | None = None  # checkpoint every N epochs; None: the configs' (100)
    set: Mapping[str, Any] = field(default_factory=dict)
    episodes: int = 100  # evaluation episodes per seed (Section 2.6.6)
    eval_seed: int = 1234  # the common scenario set
    horizon: int = 300
    reps: int = 2000  # bootstrap replications of the report's CIs
    seeds_per_unit: int | None = None  # --ray: seeds per Ray unit (None: all seeds of an algorithm)
    num_cpus: float = 1.0  # --ray: CPUs per unit
    oracle: str = "full"  # the DP frontier of the runs' task: "full" (default grid, 25 lambdas), "coarse", "none"
    budget: str = ""  # what the budget is and what it measured (shown in the command's output)


#: The presets.  ``paper``: the full protocol of Sections 2.6.5-2.6.6 (Table 3 configs).
#: ``quick``: the same pipeline on a budget that ends in about 15 minutes on this 2-core
#: machine with nothing else running -- the README's main job.
PRESETS: dict[str, Preset] = {
    "paper": Preset(
        name="paper", algorithms=registry.names(), seeds=tuple(range(9)), total_steps=6_000_000,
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
        name="quick", algorithms=registry.names(), seeds=(0, 1, 2), total_steps=400_000, steps_per_epoch=5000,
        save_model_freq=10, oracle="coarse",
        budget="7 algorithms x 3 seeds x 4e5 env steps (80 epochs of 5000 steps, Table 3 configs otherwise), "
               "100 evaluation episodes per seed, the DP frontier on a coarse grid in train and eval mode; "
               "measured 13 min 25 s on this 2-core machine with a CI run beside it (train 557 s, oracle 173 s, "
               "evaluate 33 s, report 43 s)"),
}

#: The DP oracle's resolution per preset level: (C_A points, T spacing [K], action levels, lambdas).
ORACLE_LEVELS: dict[str, tuple[int, float, int, tuple[float, ...]] | None] = {
    "full": (61, 0.5, 41, ()),  # () = exotherm.oracle.frontier.DEFAULT_LAMBDAS
    "coarse": (31, 1.0, 21, (0.0, 1.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 10000.0)),
    "none": None,
}

#: Preset fields ``--set FIELD=VALUE`` may override (``name`` and ``budget`` are descriptions).
PRESET_FIELDS = tuple(f.name for f in dataclasses.fields(Preset) if f.name not in ("name", "budget", "set"))
_ALIASES = {"algos": "algorithms"}


def _err(msg: str) -> ValueError:
    return ValueError(msg)


# ----------------------------------------------------------------------------- presets


def _check_algorithms(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [a.strip() for a in value.split(",")]
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(a, str) and a for a in value):
        raise _err(f"{where}: give a comma-separated list of algorithms such as PPO,PPOLag, got {value!r}")
    for a in value:
        registry.check_name(a)
    if len(set(value)) != len(value):
        raise _err(f"{where}: an algorithm is repeated in {','.join(value)}")
    return tuple(value)


def _check_int(value: Any, key: str, lo: int, none_ok: bool = False) -> int | None:
    if value is None and none_ok:
        return None
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise _err(f"{key} must be an integer >= {lo}{' or null' if none_ok else ''}, got {value!r}")
    return value


def resolve_preset(name: str, sets: Sequence[str] | Mapping[str, Any] = (), algos: str | Sequence[str] | None = None,
                   seeds: Any = None, total_steps: Any = None) -> Preset:
    """The preset ``name`` with the user's overrides, validated (ValueError naming the bad input)."""
    if name not in PRESETS:
        raise _err(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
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
            raise _err(f"set.{key}: not a preset field ({', '.join(PRESET_FIELDS)}) nor a dotted config key "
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
        raise _err("seeds: give at least one seed, e.g. 0-2")
    p["seeds"] = tuple(parse_seeds(list(seeds_v) if isinstance(seeds_v, tuple) else seeds_v))
    p["total_steps"] = parse_steps(p["total_steps"])
    p["steps_per_epoch"] = _check_int(p["steps_per_epoch"], "steps_per_epoch", 1, none_ok=True)
    p["save_model_freq"] = _check_int(p["save_model_freq"], "save_model_freq", 1, none_ok=True)
    p["episodes"] = _check_int(p["episodes"], "episodes", 1)
    p["eval_seed"] = _check_int(p["eval_seed"], "eval_seed", 0)
    p["horizon"] = _check_int(p["horizon"], "horizon", 1)
    p["reps"] = _check_int(p["reps"], "reps", 1)
    p["seeds_per_unit"] = _check_int(p["seeds_per_unit"], "seeds_per_unit", 1, none_ok=True)
    ncpu = p["num_cpus"]
    if isinstance(ncpu, bool) or not isinstance(ncpu, (int, float)) or ncpu <= 0:
        raise _err(f"num_cpus must be a number > 0, got {ncpu!r}")
    p["num_cpus"] = float(ncpu)
    if p.get("oracle", "full") not in ORACLE_LEVELS:
        raise _err(f"oracle must be one of {', '.join(ORACLE_LEVELS)}, got {p.get('oracle')!r}")
    if p["steps_per_epoch"] is not None and p["total_steps"] < p["steps_per_epoch"]:
        raise _err(f"total_steps ({p['total_steps']}) is less than one epoch (steps_per_epoch "
                   f"{p['steps_per_epoch']}): nothing would be trained")
    for key in ("algo_cfgs.steps_per_epoch", "logger_cfgs.save_model_freq", "train_cfgs.total_steps",
                "train_cfgs.seeds", "seed", "algo"):
        if key in config_set:
            short = {"algo_cfgs.steps_per_epoch": "steps_per_epoch", "logger_cfgs.save_model_freq": "save_model_freq",
                     "train_cfgs.total_steps": "total_steps"}.get(key, "seeds" if "seed" in key else "algorithms")
            raise _err(f"set.{key}: give it as the preset field {short} ({short}=...)")
    p["set"] = config_set
    return Preset(**p)


def sweep_spec_dict(preset: Preset, ray: bool = False) -> dict[str, Any]:
    """The preset as an ``exotherm sweep`` spec (one grid point: every algorithm at its config)."""
    fixed = dict(preset.set)
    if preset.steps_per_epoch is not None:
        fixed["algo_cfgs.steps_per_epoch"] = preset.steps_per_epoch
    if preset.save_model_freq is not None:
        fixed["logger_cfgs.save_model_freq"] = preset.save_model_freq
    spu = len(preset.seeds) if not ray or preset.seeds_per_unit is None else preset.seeds_per_unit
    return {"name": f"reproduce-{preset.name}", "algorithms": list(preset.algorithms), "seeds": list(preset.seeds),
            "seeds_per_unit": spu, "total_steps": preset.total_steps, "set": fixed,
            "evaluate": {"episodes": preset.episodes, "eval_seed": preset.eval_seed, "horizon": preset.horizon},
            "num_cpus": preset.num_cpus}


def plan(preset: Preset, ray: bool = False) -> tuple[Any, list[Any]]:
    """(sweep spec, units) of the preset; ValueError naming a bad config override."""
    from exotherm.experiments import sweep

    try:
        spec = sweep.load_spec(sweep_spec_dict(preset, ray))
    except ValueError as e:
        msg = str(e).removeprefix("sweep spec: ").replace("of the sweep", "of this reproduction")
        raise _err(msg) from None
    return spec, sweep.plan_units(spec)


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


# ----------------------------------------------------------------------------- bookkeeping


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (user + system)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m{s % 60:02d}s" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _versions(ray: bool) -> dict[str, str]:
    from exotherm.rundir.versions import study_versions

    return study_versions(ray)


def preset_dict(p: Preset) -> dict[str, Any]:
    """The preset as plain JSON-able data (as ``reproduce.json`` and ``--dry-run`` show it)."""
    d = dataclasses.asdict(p)
    d["algorithms"], d["seeds"], d["set"] = list(p.algorithms), list(p.seeds), dict(p.set)
    return d


class _Record:
    """``OUT/reproduce.json``: rewritten atomically after every stage (and on an interruption)."""

    def __init__(self, out: Path, preset: Preset, units: Sequence[Any], ident: dict, mode: str,
                 address: str | None, old: dict | None):
        from exotherm.rundir import versions

        self.path = out / REPRODUCE_FILE
        self.data: dict[str, Any] = {
            "preset": preset_dict(preset),
            "identity": ident,
            "units": [{"unit": u.uid, "algo": u.algo, "seeds": list(u.seeds), "config_hash": u.config_hash,
                       "dir": u.dirname, "epochs": u.epochs, "overrides": dict(u.overrides)} for u in units],
            "versions": _versions(mode == "ray"),
            "git": versions.git_revision(),
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "status": "running",
            "stages": {},  # stage -> wall seconds summed over every invocation
            "invocations": list((old or {}).get("invocations", [])),
        }
        self.inv: dict[str, Any] = {"started": _now(), "finished": None, "mode": mode, "address": address,
                                    "command": list(sys.argv), "status": "running", "stages": {}, "cpu_s": {},
                                    "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg")
                                    else None,
                                    "train_s": {}, "evaluate_s": {}, "oracle_s": {}, "trained": [],
                                    "skipped_training": [],
                                    "evaluated": [], "skipped_evaluation": []}
        self.data["invocations"].append(self.inv)
        self.write()

    @contextlib.contextmanager
    def timed(self, stage: str, per: str | None = None, key: str | None = None) -> Iterator[None]:
        """Add the wall (and this process's CPU) time of the block to ``stage`` (and ``per[key]``)."""
        w, c = time.time(), _cpu_s()
        try:
            yield
        finally:
            dw, dc = time.time() - w, _cpu_s() - c
            st = self.inv["stages"]
            st[stage] = st.get(stage, 0.0) + dw
            self.inv["cpu_s"][stage] = self.inv["cpu_s"].get(stage, 0.0) + dc
            if per is not None:
                self.inv[per][key] = self.inv[per].get(key, 0.0) + dw
            self.write()

    def write(self) -> None:
        from exotherm.rundir import atomic

        self.data["stages"] = self._sum("stages")
        self.data["cpu_s"] = self._sum("cpu_s")
        self.data["per_algorithm_s"] = {"train": self._sum("train_s"), "evaluate": self._sum("evaluate_s")}
        atomic.atomic_write_json(self.path, self.data)

    def _sum(self, key: str) -> dict[str, float]:
        """``invocation[key]`` (a name -> seconds dict) summed over every invocation."""
        totals: dict[str, float] = {}
        for inv in self.data["invocations"]:
            for k, v in (inv.get(key) or {}).items():
                totals[k] = totals.get(k, 0.0) + float(v)
        return totals

    def finish(self, status: str) -> None:
        self.inv["status"] = status
        self.inv["finished"] = _now()
        self.data["status"] = status
        self.write()

    def report_rows(self) -> list[tuple[str, float | None, str]]:
        """(stage, wall s, note) rows for the report: totals over invocations and this one."""
        n = len(self.data["invocations"])
        totals = self._sum("stages")
        p = self.data["preset"]
        rows: list[tuple[str, float | None, str]] = [(
            f"preset {p['name']}", None, f"{len(p['algorithms'])} algorithm(s) x {len(p['seeds'])} seed(s) x "
            f"{p['total_steps']:,} env steps, {p['steps_per_epoch'] or 'config'} steps per epoch, {p['episodes']} "
            f"evaluation episodes per seed; OUT/{REPRODUCE_FILE} holds the resolved preset")]
        for k, v in totals.items():
            rows.append((k, v, f"summed over {n} invocation(s) of exotherm reproduce; this one: "
                               f"{self.inv['stages'].get(k, 0.0):.1f} s wall, "
                               f"{self.inv['cpu_s'].get(k, 0.0):.1f} s CPU of the driver process"))
        for algo, s in self._sum("train_s").items():
            rows.append((f"train {algo}", s, "the engine's job for all seeds (vmapped), compilation included"))
        for algo, s in self._sum("evaluate_s").items():
            rows.append((f"evaluate {algo}", s, "all seeds x episodes, compilation included"))
        return rows


# ----------------------------------------------------------------------------- stages


_SPE: dict[str, int] = {}


def _spe(u: Any) -> int:
    """Steps per epoch of a unit's config."""
    if u.uid not in _SPE:
        from exotherm.runconfig import load_config

        _SPE[u.uid] = int(load_config(u.algo, dict(u.overrides)).algo_cfgs.steps_per_epoch)
    return _SPE[u.uid]


def _steps_done(u: Any, root: Path) -> int:
    """Env steps of the unit's seeds already trained (finished runs, else the latest checkpoint)."""
    from exotherm.experiments.checkpoint import list_checkpoints
    from exotherm.rundir import layout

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


def _train_stage(units: Sequence[Any], root: Path, rec: _Record, say: Callable[[str], None],
                 progress: bool) -> None:
    from exotherm.experiments import sweep
    from exotherm.rundir import layout

    total = sum(_unit_steps(u) for u in units)
    t0 = time.time()
    trained_steps = 0
    for i, u in enumerate(units, 1):
        runs = u.run_dirs(root)
        done = sum(_steps_done(v, root) for v in units)
        pct = 100.0 * done / total if total else 100.0
        if all(layout.is_finished(r) for r in runs):
            say(f"[reproduce] train {i}/{len(units)}: {u.algo} seeds {_seeds(u.seeds)}: finished before, skipped "
                f"(overall {pct:.0f}% of {total:,} env steps)")
            rec.inv["skipped_training"].append(u.algo)
            continue
        elapsed = time.time() - t0
        eta = ""
        if trained_steps > 0:
            eta = f", about {_fmt_s(elapsed / trained_steps * (total - done))} left"
        say(f"[reproduce] train {i}/{len(units)}: {u.algo} seeds {_seeds(u.seeds)} ({u.epochs} epochs) -- "
            f"overall {done:,} of {total:,} env steps done ({pct:.0f}%), stage time {_fmt_s(elapsed)}{eta}")
        before = _steps_done(u, root)
        with rec.timed("train", "train_s", u.algo):
            sweep.train_unit(u, root, progress=progress)
        trained_steps += _steps_done(u, root) - before
        rec.inv["trained"].append(u.algo)
        rec.write()


def _seeds(seeds: Sequence[int]) -> str:
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}-{s[-1]}"
    return ",".join(str(x) for x in s)


def _eval_stage(units: Sequence[Any], root: Path, rec: _Record, preset: Preset, say: Callable[[str], None],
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
        say(f"[reproduce] evaluate {i}/{n}: {u.algo} seeds {_seeds(u.seeds)} x {preset.episodes} episodes")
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
    _dp_eval(root, rec, preset, say, progress)


def _dp_eval(root: Path, rec: _Record, preset: Preset, say: Callable[[str], None], progress: bool) -> None:
    """The DP policies of the eval-mode oracle on the same scenarios (``runs/DP-*``), if it was solved."""
    from exotherm.experiments import evaluate as ev

    oracle = root / RUNS_DIR / "oracle" / "eval"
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


def _oracle_stage(units: Sequence[Any], root: Path, rec: _Record, preset: Preset, say: Callable[[str], None]) -> None:
    """The DP frontier of the runs' task, train and eval mode, into ``runs/oracle/{train,eval}`` (resumable)."""
    level = ORACLE_LEVELS[preset.oracle]
    if level is None:
        return
    from exotherm.experiments.oracle import run_oracle, same_oracle
    from exotherm.oracle.frontier import DEFAULT_LAMBDAS
    from exotherm.oracle.grid import Resolution
    from exotherm.rundir.layout import read_run

    n_ca, dT, n_a, lambdas = level
    res = Resolution(n_ca=n_ca, dT=dT, dT_hot=3 * dT, n_actions=n_a)
    info = read_run(units[0].run_dirs(root)[0])
    for mode in ("train", "eval"):
        task = info.task.replace(mode=mode, horizon=preset.horizon) if mode == "eval" else info.task
        out = root / RUNS_DIR / "oracle" / mode
        if same_oracle(out, task, info.model, res, lambdas or DEFAULT_LAMBDAS):
            say(f"[reproduce] oracle {mode} mode: solved before, skipped")
            continue
        say(f"[reproduce] oracle {mode} mode: DP frontier on a {n_ca}-point C_A x {dT:g} K grid, "
            f"{n_a} actions, {len(lambdas or DEFAULT_LAMBDAS)} lambdas")
        with rec.timed("oracle", "oracle_s", mode):
            run_oracle("lagrangian", mode, out, lambdas=lambdas or DEFAULT_LAMBDAS, task=task, model=info.model,
                       resolution=res, progress=lambda m, mode=mode: say(f"[reproduce] oracle {mode}: {m}"))
        rec.write()


def _ray_stage(spec: Any, units: Sequence[Any], root: Path, rec: _Record, address: str | None,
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


def _foreign_folders(root: Path, units: Sequence[Any]) -> list[str]:
    """Config folders under ``root/runs`` that belong to none of ``units`` (nor their PI baselines)."""
    from exotherm.experiments import sweep

    runs = root / RUNS_DIR
    if not runs.is_dir():
        return []
    from exotherm.evaluation.controllers import DP_ALGOS

    mine = {u.name for u in units} | {b.name for b in sweep.baseline_jobs(units)} | {"oracle", *DP_ALGOS}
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
                 f"{p.total_steps:,} env steps, {p.episodes} evaluation episodes per seed, in {_fmt_s(self.wall_s)}"]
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
        raise _err("--address is the Ray cluster of --ray; give --ray too")
    if isinstance(preset, Preset):
        if sets or algos is not None or seeds is not None or total_steps is not None:
            raise _err("give overrides with a preset name, not with a Preset object")
        p = validate_preset(preset)
    else:
        p = resolve_preset(str(preset), sets, algos, seeds, total_steps)
    from exotherm.rundir.atomic import check_writable_dir

    root = check_writable_dir(out if out is not None else f"runs/{p.name}", "out")
    spec, units = plan(p, ray=ray)
    ident = identity(p, units)
    old = None
    rec_path = root / REPRODUCE_FILE
    if rec_path.exists():
        try:
            old = json.loads(rec_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            raise _err(f"{rec_path} is not readable JSON; remove it (the run folders are kept) or use another --out") \
                from None
        if old.get("identity") != ident:
            raise _err(f"{root} holds a reproduction of another preset (differs in: "
                       f"{_describe_difference(old.get('identity', {}), ident)}); use another --out or remove it")
    say = echo or print
    say(f"[reproduce] preset {p.name}: {', '.join(p.algorithms)} x seeds {_seeds(p.seeds)} x {p.total_steps:,} env "
        f"steps ({p.steps_per_epoch or 'config'} per epoch), evaluation {p.episodes} episodes per seed "
        f"(eval seed {p.eval_seed}) -> {root}")
    if PRESETS.get(p.name) == p and p.budget:
        say(f"[reproduce] budget: {p.budget}")
    from exotherm.experiments import sweep

    foreign = _foreign_folders(root, units)
    if foreign:
        raise _err(f"{root / RUNS_DIR} holds run folders that are not this preset's ({', '.join(foreign)}); "
                   "use another --out or remove them")
    root.mkdir(parents=True, exist_ok=True)
    rec = _Record(root, p, units, ident, "ray" if ray else "local", address, old)
    status = "failed"
    report_path = None
    try:
        if ray:
            _ray_stage(spec, units, root, rec, address, say, progress)
            _oracle_stage(units, root, rec, p, say)
            _dp_eval(root, rec, p, say, progress)
        else:
            sweep.write_manifest(units, root, spec)
            _train_stage(units, root, rec, say, progress)
            _oracle_stage(units, root, rec, p, say)
            _eval_stage(units, root, rec, p, say, progress)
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
