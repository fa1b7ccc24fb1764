"""The robustness suite's spec (``exotherm robustness SPEC.yaml``): read, validated, as data.

:func:`load_spec` reads a YAML file (or a mapping) into a :class:`RobustnessSpec`; every error is
one line naming the field and what it takes (``robustness spec: controllers.safe_set must be one
of ['windowed', 'robust'], got 'x'``), by the run config's checks (:mod:`exotherm.schema`).  The
keys are documented in docs/evaluation.md ("Robustness suite");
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
from exotherm.safety import DEFAULT_SAFE_SET, SAFE_SETS, check_window_margin
from exotherm.schema import POS, Invalid, boolean, check_fields, check_section, choice, integer, key, names

SPEC_KEYS = ("episodes", "eval_seed", "horizon", "controllers", "perturbations")
TOP_KEYS = ("episodes", "eval_seed", "horizon")  # the scalar keys at the top level
CONTROLLER_KEYS = ("runs", "pi", "nmpc", "own", "filter", "filter_seeds", "shield", "safe_set", "window_margin",
                   "python_episodes", "dp", "dp_grid")
DP_GRID_KEYS = ("n_ca", "dT", "n_actions")
DEFAULT_EPISODES = 30  # per point and controller: 30 paired episodes resolve a violation rate of ~10 %
ROWS = "algorithm names, PI, NMPC or own controllers"


Axis = tuple[str, tuple[Any, ...]]  # (kind, values)


@dataclass(frozen=True)
class RobustnessSpec:
    """A validated robustness spec (see the module docstring and docs/evaluation.md).

    Each key of the file is a field declared with its check (:func:`exotherm.schema.key`); the
    ``controllers:`` section's keys (:data:`CONTROLLER_KEYS`) sit here flat.
    """

    lines: tuple[Axis, ...] = ()  # one-at-a-time sweeps
    grids: tuple[tuple[Axis, Axis], ...] = ()  # two-axis sweeps (full product)
    episodes: int = key(integer(1), DEFAULT_EPISODES)
    eval_seed: int = key(integer(0), sc.DEFAULT_EVAL_SEED)
    horizon: int = key(integer(1), sc.DEFAULT_HORIZON)
    runs: bool = key(boolean, True)  # the trained runs below --runs
    pi: bool = key(boolean, True)  # the PI baseline
    nmpc: bool = key(boolean, False)  # the NMPC on the noisy measurement (a few ms per step: Python)
    # users' controllers: MODULE:FACTORY or PATH.zip (evaluation.catalogue.parse_controller)
    own: tuple[str, ...] = key(names("MODULE:FACTORY or PATH.zip"), ())
    # rows also evaluated behind the predictive safety filter (Python: ~ms per step)
    filter: tuple[str, ...] = key(names(ROWS), ())
    filter_seeds: int = key(integer(1), 1)  # seeds per filtered algorithm (the first ones)
    shield: tuple[str, ...] = key(names(ROWS), ())  # rows also evaluated behind the JAX shield
    # the DP's set the filter and the shield guard: windowed (S_t) or robust
    safe_set: str = key(choice(SAFE_SETS), DEFAULT_SAFE_SET)
    # steps the guarded window is widened by on each side (windowed only): the plant's window is uncertain
    window_margin: int = key(integer(0), 0)
    # episodes of the Python rows (the first ones); None: episodes
    python_episodes: int | None = key(integer(1, optional=True), None)
    # rows DP-plant (the DP solved for each point's plant) and DP-nominal (solved for the nominal)
    dp: bool = key(boolean, False)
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
    """The one-line error of a spec's ``field`` found after validation: ``robustness spec: <field>: <msg>``."""
    return ValueError(f"robustness spec: {field}: {msg}")


def _axis(entry: Any, where: str, horizon: int) -> tuple[str, tuple]:
    if not isinstance(entry, Mapping):
        raise ValueError(f"{where} must be a mapping with kind and values, got {entry!r}")
    check_section(entry, {"kind": choice(pert.KINDS), "values": _values}, where, {})
    kind, values = entry["kind"], entry["values"]
    out = []
    for j, v in enumerate(values):
        try:
            out.append(pert.check_value(kind, v, horizon))
        except ValueError as e:
            raise ValueError(f"{where}.values[{j}] {e}") from None
    if len(set(out)) != len(out):
        raise ValueError(f"{where}.values must not repeat a value, got {values!r}")
    return kind, tuple(out)


def _values(v: Any) -> Any:
    if not isinstance(v, list) or not v:
        raise Invalid("must be a non-empty list")
    return v


def _dp_grid(grid: Any) -> cat.SolvedDP:
    default = cat.SolvedDP()
    checks = {"n_ca": integer(2), "dT": POS, "n_actions": integer(2)}
    given = check_section({} if grid is None else grid, checks, "controllers.dp_grid",
                          {("controllers", "dp_grid", k): getattr(default, k) for k in DP_GRID_KEYS})
    dp_grid = cat.SolvedDP(**given)
    try:
        dp_grid.resolution()
    except ValueError as e:
        raise ValueError(f"controllers.dp_grid {e}") from None
    return dp_grid


def _perturbations(perts: Any, horizon: int) -> tuple[list[Axis], list[tuple[Axis, Axis]]]:
    if not isinstance(perts, list) or not perts:
        raise ValueError(f"perturbations must be a non-empty list, got {perts!r}")
    lines: list[Axis] = []
    grids: list[tuple[Axis, Axis]] = []
    for i, entry in enumerate(perts):
        where = f"perturbations[{i}]"
        if not (isinstance(entry, Mapping) and "grid" in entry):
            lines.append(_axis(entry, where, horizon))
            continue
        if set(entry) != {"grid"}:
            raise ValueError(f"{where}: a grid entry holds only grid: [{{kind, values}}, {{kind, values}}]")
        axes = entry["grid"]
        if not isinstance(axes, list) or len(axes) != 2:
            raise ValueError(f"{where}.grid must be a list of two axes, got {axes!r}")
        ax, ay = (_axis(a, f"{where}.grid[{j}]", horizon) for j, a in enumerate(axes))
        if ax[0] == ay[0]:
            raise ValueError(f"{where}.grid[1].kind must differ from grid[0].kind ({ax[0]})")
        grids.append((ax, ay))
    return lines, grids


def load_spec(source: str | Path | Mapping[str, Any]) -> RobustnessSpec:
    """Read (YAML) and validate a robustness spec; one-line ``ValueError`` naming the field otherwise."""
    data = read_spec_file(source, "robustness spec")
    try:
        unknown = set(data) - set(SPEC_KEYS)
        if unknown:
            raise ValueError(f"unknown key {sorted(unknown)[0]}; valid keys: {list(SPEC_KEYS)}")
        top = check_fields(RobustnessSpec, {k: data[k] for k in TOP_KEYS if k in data}, "", TOP_KEYS)
        ctl = data.get("controllers") or {}
        if not isinstance(ctl, Mapping):
            raise ValueError(f"controllers must be a mapping, got {ctl!r}")
        flat = tuple(k for k in CONTROLLER_KEYS if k != "dp_grid")
        unknown = set(ctl) - set(CONTROLLER_KEYS)
        if unknown:
            raise ValueError(f"unknown key controllers.{sorted(unknown)[0]}; valid keys of controllers: "
                             f"{sorted(CONTROLLER_KEYS)}")
        controllers = check_fields(RobustnessSpec, {k: v for k, v in ctl.items() if k != "dp_grid"},
                                   "controllers", flat)
        try:
            check_window_margin(controllers.get("window_margin", 0), controllers.get("safe_set", DEFAULT_SAFE_SET))
        except ValueError as e:
            raise ValueError(f"controllers.{e}") from None
        dp_grid = _dp_grid(ctl.get("dp_grid"))
        lines, grids = _perturbations(data.get("perturbations"), top["horizon"])
    except ValueError as e:
        raise ValueError(f"robustness spec: {e}") from None
    return RobustnessSpec(lines=tuple(lines), grids=tuple(grids), dp_grid=dp_grid, **top, **controllers)


def spec_dict(spec: RobustnessSpec) -> dict:
    """The spec as JSON-able data (tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(spec)))
