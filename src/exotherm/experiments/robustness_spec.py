"""The robustness suite's spec (``exotherm robustness SPEC.yaml``): read, validated, as data.

:func:`load_spec` reads a YAML file (or a mapping) into a :class:`RobustnessSpec`; every error is
one line naming the field and what it takes (``robustness spec: controllers.safe_set: must be one
of windowed, robust, got 'x'``).  The keys are documented in docs/evaluation.md ("Robustness suite");
:mod:`exotherm.experiments.robustness` runs a spec.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exotherm.evaluation import catalogue as cat
from exotherm.evaluation import perturbations as pert
from exotherm.evaluation import scenarios as sc
from exotherm.experiments.sweep.spec import read_spec_file
from exotherm.safety import DEFAULT_SAFE_SET, SAFE_SETS

SPEC_KEYS = ("episodes", "eval_seed", "horizon", "controllers", "perturbations")
CONTROLLER_KEYS = ("runs", "pi", "nmpc", "own", "filter", "filter_seeds", "shield", "safe_set", "python_episodes",
                   "dp", "dp_grid")
DP_GRID_KEYS = ("n_ca", "dT", "n_actions")
DEFAULT_EPISODES = 30  # per point and controller: 30 paired episodes resolve a violation rate of ~10 %


Axis = tuple[str, tuple[Any, ...]]  # (kind, values)


@dataclass(frozen=True)
class RobustnessSpec:
    """A validated robustness spec (see the module docstring and docs/evaluation.md)."""

    lines: tuple[Axis, ...] = ()  # one-at-a-time sweeps
    grids: tuple[tuple[Axis, Axis], ...] = ()  # two-axis sweeps (full product)
    episodes: int = DEFAULT_EPISODES
    eval_seed: int = sc.DEFAULT_EVAL_SEED
    horizon: int = sc.DEFAULT_HORIZON
    runs: bool = True  # the trained runs below --runs
    pi: bool = True  # the PI baseline
    nmpc: bool = False  # the NMPC on the noisy measurement (a few ms per step: Python)
    own: tuple[str, ...] = ()  # users' controllers: MODULE:FACTORY or PATH.zip (evaluation.catalogue.parse_controller)
    filter: tuple[str, ...] = ()  # rows (algorithms, PI, NMPC, own) also evaluated behind the predictive safety filter
    filter_seeds: int = 1  # seeds per filtered algorithm (the first ones: ~ms per step too)
    shield: tuple[str, ...] = ()  # rows (algorithms, PI, NMPC, own) also evaluated behind the JAX shield
    safe_set: str = DEFAULT_SAFE_SET  # the DP's set the filter and the shield guard: windowed (S_t) or robust
    python_episodes: int | None = None  # episodes of the Python rows (the first ones); None: episodes
    dp: bool = False  # rows DP-plant (the DP solved for each point's plant) and DP-nominal (solved for the nominal)
    dp_grid: cat.SolvedDP = cat.SolvedDP()  # the DP's grid (n_ca, dT [K], n_actions): DP rows, filter, shield

    def episodes_of(self, kind: str) -> int:
        """Episodes of a controller of ``kind``: the Python ones may take the first ``python_episodes``."""
        if kind == "python" and self.python_episodes is not None:
            return min(self.python_episodes, self.episodes)
        return self.episodes

    def points(self, task: Any) -> tuple[pert.Point, ...]:
        """Every point, the nominal one first; each line with its nominal value (of the eval ``task``)."""
        pts: list[pert.Point] = [()]
        for kind, values in self.lines:
            nominal = pert.nominal_value(kind, task)
            pts += [((kind, v),) for v in sorted({*values, nominal})]
        for (kx, vx), (ky, vy) in self.grids:
            pts += [((kx, x), (ky, y)) for y in vy for x in vx]
        return tuple(dict.fromkeys(pts))


def spec_error(field: str, msg: str) -> ValueError:
    """The one-line error of a spec's ``field``: ``robustness spec: <field>: <msg>``."""
    return ValueError(f"robustness spec: {field}: {msg}")


_err = spec_error


def _bool(d: Mapping, key: str, default: bool, where: str) -> bool:
    v = d.get(key, default)
    if not isinstance(v, bool):
        raise _err(f"{where}{key}", f"must be true or false, got {v!r}")
    return v


def _int(d: Mapping, key: str, default: int, where: str, lo: int) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise _err(f"{where}{key}", f"must be an integer >= {lo}, got {v!r}")
    return v


def _positive(d: Mapping, key: str, default: float, where: str) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v != v or v == float("inf"):
        raise _err(f"{where}{key}", f"must be a positive number, got {v!r}")
    return float(v)


def _names(d: Mapping, key: str, what: str) -> tuple[str, ...]:
    v = d.get(key) or []
    if not isinstance(v, list) or not all(isinstance(a, str) and a for a in v):
        raise _err(f"controllers.{key}", f"must be a list of {what}, got {v!r}")
    if len(set(v)) != len(v):
        raise _err(f"controllers.{key}", f"repeats a name: {v!r}")
    return tuple(v)


def _axis(entry: Any, where: str, horizon: int) -> tuple[str, tuple]:
    if not isinstance(entry, Mapping):
        raise _err(where, f"must be a mapping with kind and values, got {entry!r}")
    unknown = set(entry) - {"kind", "values"}
    if unknown:
        raise _err(f"{where}.{sorted(unknown)[0]}", "unknown key (kind, values)")
    kind = entry.get("kind")
    if kind not in pert.KINDS:
        raise _err(f"{where}.kind", f"must be one of {', '.join(pert.KINDS)}, got {kind!r}")
    values = entry.get("values")
    if not isinstance(values, list) or not values:
        raise _err(f"{where}.values", f"must be a non-empty list, got {values!r}")
    out = []
    for j, v in enumerate(values):
        try:
            out.append(pert.check_value(kind, v, horizon))
        except ValueError as e:
            raise _err(f"{where}.values[{j}]", str(e)) from None
    if len(set(out)) != len(out):
        raise _err(f"{where}.values", f"repeats a value: {values!r}")
    return kind, tuple(out)


def load_spec(source: str | Path | Mapping[str, Any]) -> RobustnessSpec:
    """Read (YAML) and validate a robustness spec; ``ValueError`` naming the field otherwise."""
    data = read_spec_file(source, "robustness spec")
    unknown = set(data) - set(SPEC_KEYS)
    if unknown:
        raise _err(sorted(unknown)[0], f"unknown key; the keys are {', '.join(SPEC_KEYS)}")
    episodes = _int(data, "episodes", DEFAULT_EPISODES, "", 1)
    eval_seed = _int(data, "eval_seed", sc.DEFAULT_EVAL_SEED, "", 0)
    horizon = _int(data, "horizon", sc.DEFAULT_HORIZON, "", 1)
    ctl = data.get("controllers") or {}
    if not isinstance(ctl, Mapping):
        raise _err("controllers", f"must be a mapping, got {ctl!r}")
    unknown = set(ctl) - set(CONTROLLER_KEYS)
    if unknown:
        raise _err(f"controllers.{sorted(unknown)[0]}", f"unknown key; the keys are {', '.join(CONTROLLER_KEYS)}")
    filt = _names(ctl, "filter", "algorithm names")
    shield = _names(ctl, "shield", "algorithm names, PI, NMPC or own controllers")
    safe_set = ctl.get("safe_set", DEFAULT_SAFE_SET)
    if safe_set not in SAFE_SETS:
        raise _err("controllers.safe_set", f"must be one of {', '.join(SAFE_SETS)}, got {safe_set!r}")
    own = ctl.get("own") or []
    if not isinstance(own, list) or not all(isinstance(a, str) and a for a in own):
        raise _err("controllers.own", f"must be a list of MODULE:FACTORY or PATH.zip, got {own!r}")
    grid = ctl.get("dp_grid") or {}
    if not isinstance(grid, Mapping) or set(grid) - set(DP_GRID_KEYS):
        raise _err("controllers.dp_grid", f"must be a mapping with keys among {', '.join(DP_GRID_KEYS)}, got {grid!r}")
    default = cat.SolvedDP()
    try:
        dp_grid = cat.SolvedDP(n_ca=_int(grid, "n_ca", default.n_ca, "controllers.dp_grid.", 2),
                               dT=_positive(grid, "dT", default.dT, "controllers.dp_grid."),
                               n_actions=_int(grid, "n_actions", default.n_actions, "controllers.dp_grid.", 2))
        dp_grid.resolution()
    except ValueError as e:
        raise _err("controllers.dp_grid", str(e)) from None
    perts = data.get("perturbations")
    if not isinstance(perts, list) or not perts:
        raise _err("perturbations", f"must be a non-empty list, got {perts!r}")
    lines: list[Axis] = []
    grids: list[tuple[Axis, Axis]] = []
    for i, entry in enumerate(perts):
        where = f"perturbations[{i}]"
        if isinstance(entry, Mapping) and "grid" in entry:
            if set(entry) != {"grid"}:
                raise _err(where, "a grid entry holds only grid: [{kind, values}, {kind, values}]")
            axes = entry["grid"]
            if not isinstance(axes, list) or len(axes) != 2:
                raise _err(f"{where}.grid", f"must be a list of two axes, got {axes!r}")
            ax, ay = (_axis(a, f"{where}.grid[{j}]", horizon) for j, a in enumerate(axes))
            if ax[0] == ay[0]:
                raise _err(f"{where}.grid[1].kind", f"must differ from grid[0].kind ({ax[0]})")
            grids.append((ax, ay))
        else:
            lines.append(_axis(entry, where, horizon))
    return RobustnessSpec(lines=tuple(lines), grids=tuple(grids), episodes=episodes, eval_seed=eval_seed,
                          horizon=horizon, runs=_bool(ctl, "runs", True, "controllers."),
                          pi=_bool(ctl, "pi", True, "controllers."), nmpc=_bool(ctl, "nmpc", False, "controllers."),
                          own=tuple(own), filter=filt,
                          filter_seeds=_int(ctl, "filter_seeds", 1, "controllers.", 1),
                          shield=shield, safe_set=str(safe_set),
                          python_episodes=None if ctl.get("python_episodes") is None else _int(
                              ctl, "python_episodes", 1, "controllers.", 1),
                          dp=_bool(ctl, "dp", False, "controllers."), dp_grid=dp_grid)


def spec_dict(spec: RobustnessSpec) -> dict:
    """The spec as JSON-able data (tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(spec)))
