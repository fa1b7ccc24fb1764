"""``exotherm oracle``: the exact optimum of the task by dynamic programming, written to a folder.

Writes ``summary.json`` (task, grid, timings, each solved objective's E[R] and E[C], the
frontier and the best reward at the cost limit), ``frontier.csv``, ``policy_<name>.npz``
(value, reward-to-go, cost-to-go and policy tables of the cost and reward objectives and of
the two Lagrangian policies whose mixture is optimal at the cost limit) and, from the CLI,
``figure_frontier.png``.  Inputs are checked before any work starts; every file is written
atomically.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.oracle import dp, frontier, rollout
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution, make_grid
from exotherm.oracle.policy import DPPolicy
from exotherm.oracle.tables import Tables, build_tables, check_memory, n_candidates
from exotherm.runconfig import DEFAULT_COST_LIMIT
from exotherm.runconfig.overrides import env_configs, env_sets
from exotherm.rundir.atomic import atomic_write_bytes, atomic_write_json, check_writable_dir
from exotherm.rundir.oracle_file import FRONTIER_FILE, SUMMARY_FILE, policy_file, policy_npz
from exotherm.task.config import TaskConfig

DEFAULT_ROLLOUTS = 200
ROLLOUT_SEED = 0


@dataclass(frozen=True)
class OracleResult:
    out: Path
    mode: str
    points: list[frontier.FrontierPoint]
    summary: dict[str, Any]
    solutions: dict[str, dp.Solution]
    tables: Tables

    def text(self) -> str:
        s = self.summary
        lines = [f"exotherm oracle ({self.mode} mode, grid {s['grid']['n_ca']} x {s['grid']['n_T']}, "
                 f"{s['grid']['n_candidates']} actions): {s['seconds']['total']:.1f} s"]
        for p in self.points:
            lam = "cost objective" if p.lam is None else f"lambda = {p.lam:g}"
            lines.append(f"  {lam:>18}: E[R] = {p.expected_reward:12.1f}  E[C] = {p.expected_cost:9.2f}")
        if s.get("reward_at_cost_limit") is not None:
            lines.append(f"  best E[R] with E[C] <= {s['cost_limit']:g}: {s['reward_at_cost_limit']:.1f}")
        elif "cost_limit" in s:
            lines.append(f"  no policy has E[C] <= {s['cost_limit']:g} (min E[C] = {s['expected_cost']:.2f})")
        lines.append(f"  wrote {self.out}")
        return "\n".join(lines)


def _frontier_csv(points: Sequence[frontier.FrontierPoint]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["objective", "lambda", "expected_reward", "expected_cost", "on_hull"])
    on = {id(p) for p in frontier.hull(points)}
    for p in points:
        w.writerow(["cost" if p.lam is None else "lagrangian", "" if p.lam is None else p.lam,
                    f"{p.expected_reward:.6g}", f"{p.expected_cost:.6g}", int(id(p) in on)])
    return buf.getvalue().encode()


def run_oracle(objective: str, mode: str, out: str | Path, lambdas: Sequence[float] = frontier.DEFAULT_LAMBDAS,
               overrides: dict[str, Any] | None = None, resolution: Resolution = DEFAULT_RESOLUTION,
               cost_limit: float = DEFAULT_COST_LIMIT, progress: Callable[[str], None] | None = None,
               rollouts: int = DEFAULT_ROLLOUTS, task: TaskConfig | None = None,
               model: CSTRParams | None = None) -> OracleResult:
    """Solve ``objective`` ("cost", "reward" or "lagrangian": the lambda sweep and the frontier).

    ``overrides``: settings of the task and model in the ``--set`` grammar (``{"task.dt": 0.2}``,
    :func:`exotherm.runconfig.overrides.env_sets`).

    ``rollouts``: episodes (true state, noise off) of the cost- and reward-optimal policies whose
    realised sums, lengths and terminations go into ``summary["rollouts"]`` (0: none).
    ``task``/``model``: start from these instead of the defaults (``overrides`` apply on top).
    """
    say = progress or (lambda _msg: None)
    dp.objective(objective, 0.0)  # validates the name
    # the frontier always includes its two ends: lambda = 0 (max E[R]) and the cost objective
    lambdas = frontier.check_lambdas([0.0, *lambdas]) if objective == "lagrangian" else ()
    if isinstance(rollouts, bool) or not isinstance(rollouts, (int, np.integer)) or rollouts < 0:
        raise ValueError(f"rollouts must be an integer >= 0, got {rollouts!r}")
    if isinstance(cost_limit, bool) or not np.isfinite(cost_limit) or cost_limit < 0:
        raise ValueError(f"cost_limit must be a finite number >= 0, got {cost_limit!r}")
    if "mode" in env_sets(overrides)["task"]:
        raise ValueError("task.mode: the oracle's mode is its own argument (mode), not a setting")
    task, model = env_configs(overrides, task, model)
    task = task.replace(mode=mode)
    check_memory(make_grid(model, task, resolution), n_candidates(resolution, task), task.horizon)
    out = check_writable_dir(out)

    t0 = time.perf_counter()
    say(f"transition tables ({mode} mode)")
    tables = build_tables(model, task, resolution)
    t_tables = time.perf_counter() - t0
    objs = {"cost": [dp.objective("cost")], "reward": [dp.objective("reward")],
            "lagrangian": [dp.objective("cost")] + [dp.objective("reward") if lam == 0 else
                                                    dp.objective("lagrangian", lam) for lam in lambdas]}[objective]
    solutions: dict[str, dp.Solution] = {}
    points = []
    for i, obj in enumerate(objs, 1):
        name = obj.name if obj.lam is None or obj.name == "reward" else f"lambda={obj.lam:g}"
        say(f"[{i}/{len(objs)}] {name}")
        sol = dp.solve(tables, task, obj)
        solutions[name] = sol
        points.append(frontier.FrontierPoint(lam=None if obj.name == "cost" else obj.lam,  # reward: lam = 0
                                             expected_reward=sol.expected_reward, expected_cost=sol.expected_cost))
    total = time.perf_counter() - t0
    summary: dict[str, Any] = {
        "mode": mode, "objective": objective, "task": asdict(task), "model": asdict(model),
        "resolution": asdict(resolution), "lambdas": list(lambdas),
        "grid": {"n_ca": int(tables.grid.ca.size), "n_T": int(tables.grid.T.size),
                 "T_range": [float(tables.grid.T[0]), float(tables.grid.T[-1])],
                 "n_candidates": int(tables.actions.shape[1])},
        "seconds": {"tables": t_tables, "total": total},
        "smoothness_error_bound": task.weight_smooth * 4.0 * (task.horizon - 1),
        "bound": "the DP policy sees the true state, t and whether the jump has happened; up to the grid error "
                 "its values bound every policy of the task, those acting on noisy observations included",
        "solutions": {k: {"lambda": s.objective.lam, "expected_reward": s.expected_reward,
                          "expected_cost": s.expected_cost} for k, s in solutions.items()},
        "frontier": [asdict(p) for p in points],
    }
    if "cost" in solutions:
        summary["expected_cost"] = solutions["cost"].expected_cost
    if "reward" in solutions:
        summary["expected_reward"] = solutions["reward"].expected_reward
    if rollouts:
        summary["rollouts"] = _rollouts(tables, solutions, rollouts, say)
        summary["seconds"]["total"] = time.perf_counter() - t0
    if objective == "lagrangian":
        summary["cost_limit"] = float(cost_limit)
        summary["hull"] = [asdict(p) for p in frontier.hull(points)]
        best = frontier.reward_at(points, cost_limit)
        summary["cost_limit_feasible"] = bool(np.isfinite(best))  # False: min E[C] > d, no policy meets it
        summary["reward_at_cost_limit"] = best if np.isfinite(best) else None
    keep = {k: s for k, s in solutions.items() if k in ("cost", "reward") or k in _bracketing(points, cost_limit)}
    for name, sol in keep.items():
        atomic_write_bytes(policy_file(out, name), policy_npz(tables, sol))
    atomic_write_bytes(out / FRONTIER_FILE, _frontier_csv(points))
    atomic_write_json(out / SUMMARY_FILE, summary)
    return OracleResult(out=out, mode=mode, points=points, summary=summary, solutions=solutions, tables=tables)


def same_oracle(out: str | Path, task: TaskConfig, model: CSTRParams, resolution: Resolution,
                lambdas: Sequence[float]) -> bool:
    """Whether ``out`` holds a lagrangian oracle of exactly this task, model, grid and lambdas (resume)."""
    path = Path(out) / SUMMARY_FILE
    try:
        s = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return (s.get("objective") == "lagrangian" and s.get("task") == json.loads(json.dumps(asdict(task)))
            and s.get("model") == asdict(model) and s.get("resolution") == asdict(resolution)
            and s.get("lambdas") == list(frontier.check_lambdas([0.0, *lambdas])))


def _rollouts(tables: Tables, solutions: dict[str, dp.Solution], n: int, say: Callable[[str], None]) -> dict:
    """Realised episodes of the cost- and reward-optimal policies (true state, noise off)."""
    ca0, T0, k = rollout.initial_draws(tables.task, n, ROLLOUT_SEED)
    out = {}
    for name in ("cost", "reward"):
        if name not in solutions:
            continue
        say(f"rollouts of the {name}-optimal policy ({n} episodes)")
        ep = rollout.run(DPPolicy.from_solution(tables, solutions[name]), ca0, T0, k)
        out[name] = {"episodes": n, "seed": ROLLOUT_SEED, "mean_reward": float(ep.reward.mean()),
                     "mean_cost": float(ep.cost.mean()), "mean_length": float(ep.length.mean()),
                     "terminated": float(ep.terminated.mean()), "terminated_on_purpose": float(ep.on_purpose.mean())}
    return out


def _bracketing(points: Sequence[frontier.FrontierPoint], d: float) -> set[str]:
    """Names of the two hull policies whose mixture is optimal at E[C] = d."""
    h = [p for p in frontier.hull(points) if p.lam is not None]
    name = {0.0: "reward"}
    names = set()
    for a, b in zip(h, h[1:], strict=False):
        if a.expected_cost <= d <= b.expected_cost:
            names |= {name.get(a.lam, f"lambda={a.lam:g}"), name.get(b.lam, f"lambda={b.lam:g}")}
    if h and d >= h[-1].expected_cost:
        names.add(name.get(h[-1].lam, f"lambda={h[-1].lam:g}"))
    return names
