"""Any controller on the protocol, placed against the study: ``exotherm evaluate --controller``.

    from exotherm.experiments.own import evaluate_own
    res = evaluate_own(MyController(), "runs/study", name="mine", oracle="runs/oracle-eval")
    res.episodes, res.gap_dp_pct

The controller (an object with ``act(obs)`` and optionally ``reset``, a callable, ``"MODULE:FACTORY"``,
``"PATH.zip"`` of Stable-Baselines3, or any :class:`~exotherm.evaluation.catalogue.ControllerSpec`) is
rolled out on the protocol's scenarios into ``<out>/<name>/eval/`` -- where ``exotherm report`` finds it,
as a row of Table 5, of the distance-to-the-DP table and of the gap figure -- and, when asked, behind
the predictive safety filter and the JAX shield (rows ``<name>+filter``, ``<name>+shield``).  With an
eval-mode oracle folder its DP policies are evaluated beside it (once) and the gap is the reward it
loses against the DP's reward-optimal policy on the same scenarios, in % of |DP reward|.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from exotherm.evaluation import catalogue as cat
from exotherm.evaluation.scenarios import DEFAULT_EPISODES, DEFAULT_EVAL_SEED, DEFAULT_HORIZON, eval_task
from exotherm.evaluation.store import read_episodes
from exotherm.evaluation.user import Checked
from exotherm.experiments.evaluate import (
    avoidable_fn,
    dp_policies,
    evaluate_controller,
    evaluate_oracle,
    oracle_evaluated,
)
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION
from exotherm.rundir.atomic import check_writable_dir
from exotherm.task.config import TaskConfig


@dataclass
class OwnResult:
    """A controller's episodes (its rows and its wrapped rows), and its gap to the DP (NaN without an oracle)."""

    episodes: pd.DataFrame
    gap_dp_pct: dict[str, float]  # per row: 100 (R_DP - R) / |R_DP| on the same scenarios
    folders: list[Path]
    wall_s: float

    def summary(self) -> str:
        lines = []
        for algo, df in self.episodes.groupby("algo", sort=False):
            gap = self.gap_dp_pct.get(str(algo), float("nan"))
            lines.append(f"  {algo:14s} {df.episode.nunique()} episodes: mean return {df['return'].mean():10.1f}  "
                         f"mean cost {df.cost.mean():8.1f}  violations {df.violations.mean():6.2f}"
                         + (f"  gap to the DP {gap:.1f} %" if gap == gap else ""))
        return "\n".join([*lines, *(f"  written: {f}" for f in self.folders), f"  wall time {self.wall_s:.1f} s"])


class _Given(cat.ControllerSpec):
    """A controller object handed in from Python (not picklable, so not for Ray)."""

    def __init__(self, name: str, obj: Any) -> None:
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "obj", obj)

    @property
    def fingerprint(self) -> str:
        return f"python:{type(self.obj).__module__}.{type(self.obj).__qualname__}"

    def build_python(self, model: CSTRParams, task: TaskConfig) -> Any:
        return Checked(self.obj, self.name)

    def __hash__(self) -> int:
        return id(self)


def as_spec(controller: Any, name: str | None = None) -> cat.ControllerSpec:
    """The catalogue entry of ``controller``: a spec as given, a ``--controller`` string, or an object."""
    if isinstance(controller, cat.ControllerSpec):
        return controller
    if isinstance(controller, (str, Path)):
        return cat.parse_controller(str(controller), name)
    default = getattr(controller, "name", None) or getattr(controller, "__name__", None) or type(controller).__name__
    return _Given(name or str(default), controller)


def evaluate_own(controller: Any, out: str | Path, name: str | None = None, model: CSTRParams | None = None,
                 task: TaskConfig | None = None, episodes: int = DEFAULT_EPISODES, eval_seed: int = DEFAULT_EVAL_SEED,
                 horizon: int = DEFAULT_HORIZON, oracle: str | Path | None = None, safety_filter: bool = False,
                 shield: bool = False, safe_set: str | None = None, workers: int = 1,
                 progress: bool = False, window_margin: int = 0, filter_noise_sigmas: float = 0.0) -> OwnResult:
    """Evaluate ``controller`` by the protocol into ``<out>/<name>/`` (and its wrapped rows); see the module.

    (model, task): the plant it is evaluated on (default: the study's nominal reactor, eval mode).
    ``safety_filter``/``shield``: also behind the predictive safety filter on the DP's set / the JAX shield,
    ``safe_set`` ``"windowed"`` (default) or ``"robust"``, its window widened by ``window_margin`` steps on each
    side; the filter plans from the ``filter_noise_sigmas`` corner of the measurement box.  ``workers``: processes
    for the rollout.
    """
    from exotherm.reports.frontier import DP_REFERENCE, dp_gap_pct

    t0 = time.perf_counter()
    out = check_writable_dir(out, "--out")
    model = CSTRParams() if model is None else model
    task = eval_task(TaskConfig() if task is None else task, horizon)
    base = as_spec(controller, name)
    specs: list[cat.ControllerSpec] = [base]
    if safety_filter:
        specs.append(cat.Filtered(inner=base, safe_set=safe_set, window_margin=window_margin,
                                  noise_sigmas=filter_noise_sigmas))
    if shield:
        specs.append(cat.Shielded(inner=base, safe_set=safe_set or "windowed", progress=progress,
                                  window_margin=window_margin))
    dp = None if oracle is None else dp_policies(oracle, model, task)
    # behind a safety layer every row gets the avoidable steps above T_hard (the DP's per-scenario verdict)
    columns = avoidable_fn(model, task, episodes, eval_seed, horizon, DEFAULT_RESOLUTION) if len(specs) > 1 else None
    frames, folders = [], []
    for spec in specs:
        ctrl = spec.build_python(model, task)
        folder = out / spec.name
        frames.append(evaluate_controller(folder, ctrl, model, task, episodes, eval_seed, horizon,
                                          {"policy": spec.fingerprint, "kind": "baseline", "own": True},
                                          workers, progress, columns))
        folders.append(folder)
    eps = pd.concat(frames, ignore_index=True)
    gaps: dict[str, float] = {}
    if dp is not None:
        if not oracle_evaluated(oracle, out, episodes, eval_seed, horizon):
            evaluate_oracle(oracle, out, episodes, eval_seed, horizon, progress=progress, policies=dp)

        ref = read_episodes(out / DP_REFERENCE)
        gaps = {str(algo): dp_gap_pct(ref, rows) for algo, rows in eps.groupby("algo", sort=False)}
    return OwnResult(episodes=eps, gap_dp_pct=gaps, folders=folders, wall_s=time.perf_counter() - t0)
