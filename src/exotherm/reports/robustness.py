"""The robustness suite's summary: one table and its figures (``exotherm robustness``, the report).

Reads a robustness folder (``plan.json`` and ``points/<point>/<controller>.parquet``, see
:mod:`exotherm.experiments.robustness`) and writes

* ``robustness.{md,csv,tex}``: per perturbation, value and controller the episodes, median
  return, mean violations (steps T > T_soft) per episode, the share of episodes with any
  violation, mean steps above T_hard and the median peak T; where the spec has ``controllers.dp``,
  the reward lost against the point's own DP and the avoidable steps above T_hard per episode
  (the DP's per-scenario verdict of the point's plant);
* ``figures/robustness_<kind>.{png,pdf}``: violations and median return vs each one-at-a-time
  perturbation, one line per controller; ``figures/robustness_<kx>_x_<ky>``: heat maps of a
  two-axis grid, one column per controller.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from exotherm.evaluation.controllers import FILTER_SUFFIX, SHIELD_SUFFIX
from exotherm.evaluation.perturbations import UNITS
from exotherm.reports.figures import RC, distinct_colors, pyplot, save_figure
from exotherm.reports.study import unfiltered
from exotherm.reports.tables import Table
from exotherm.rundir import layout

FIGURES_DIR = "figures"
#: (column of the summary, label, format)
METRICS = (
    ("median_return", "median return", "{:,.0f}"),
    ("mean_violations", "violations / episode", "{:.1f}"),
    ("violating_pct", "episodes with violations [%]", "{:.0f}"),
    ("mean_hard_violations", "steps > T_hard / episode", "{:.1f}"),
    ("median_max_T", "median peak T [K]", "{:.1f}"),
)


def is_robustness_dir(folder: str | Path) -> bool:
    return (Path(folder) / layout.ROBUSTNESS_PLAN).is_file()


def _plan(folder: Path) -> dict:
    return json.loads((folder / layout.ROBUSTNESS_PLAN).read_text(encoding="utf-8"))


def _fmt(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "-".join(str(int(x)) for x in v)
    return f"{v:g}"


def load_episodes(folder: str | Path) -> pd.DataFrame:
    """Every finished (point, controller) of the folder, one row per episode (``.json`` present)."""
    folder = Path(folder)
    frames = []
    for meta in sorted((folder / layout.ROBUSTNESS_POINTS).glob("*/*.json")):
        pq = meta.with_suffix(".parquet")
        if pq.exists():
            frames.append(pd.read_parquet(pq))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def summary_frame(folder: str | Path) -> pd.DataFrame:
    """One row per (perturbation, value, controller): the metrics of :data:`METRICS`.

    A line's nominal value is the nominal point's episodes; a grid's rows name both kinds.
    """
    folder = Path(folder)
    plan = _plan(folder)
    eps = load_episodes(folder)
    if eps.empty:
        return pd.DataFrame()
    agg = eps.groupby(["point", "controller"], sort=False).agg(
        episodes=("return", "size"), median_return=("return", "median"), mean_violations=("violations", "mean"),
        violating_pct=("violations", lambda v: 100.0 * float(np.mean(np.asarray(v) > 0))),
        mean_hard_violations=("hard_violations", "mean"), median_max_T=("max_T", "median")).reset_index()
    gaps, avoid = _plant_dp_gaps(eps), _avoidable(eps)
    order = plan["controllers"]
    rows = []
    for p in plan["points"]:
        axes = p["axes"]
        got = agg[agg.point == p["name"]]
        if not axes:
            kind, value = "nominal", ""
        elif len(axes) == 1:
            kind, value = axes[0][0], _fmt(axes[0][1])
        else:
            kind, value = " x ".join(a[0] for a in axes), ", ".join(_fmt(a[1]) for a in axes)
        for c in order:
            r = got[got.controller == c]
            if len(r):
                rows.append({"perturbation": kind, "value": value, "controller": c, "point": p["name"],
                             **{k: r.iloc[0][k] for k in ("episodes",) + tuple(m[0] for m in METRICS)},
                             **({GAP: gaps.get((p["name"], c), np.nan)} if gaps else {}),
                             **({AVOID: avoid.get((p["name"], c), np.nan)} if avoid else {})})
    return pd.DataFrame(rows)


GAP = "gap_to_plant_dp_pct"
GAP_LABEL = "reward lost vs the plant's DP [%]"


def _plant_dp_gaps(eps: pd.DataFrame) -> dict[tuple[str, str], float]:
    """(point, controller) -> 100 (R_DP - R) / |R_DP| of the mean returns over the episodes both have, where
    the point has a ``DP-plant`` row (the DP solved for that point's plant: what was achievable there)."""
    dp = eps[eps.controller == "DP-plant"]
    out: dict[tuple[str, str], float] = {}
    for (point, c), g in eps.groupby(["point", "controller"], sort=False):
        ref = dp[dp.point == point].set_index("episode")["return"]
        common = g[g.episode.isin(ref.index)]
        if ref.empty or common.empty:
            continue
        r_dp = float(ref.loc[common.episode].mean())
        out[point, c] = 100.0 * (r_dp - float(common["return"].mean())) / abs(r_dp)
    return out


AVOID = "mean_avoidable_hard_violations"
AVOID_LABEL = "avoidable steps > T_hard / episode"


def _avoidable(eps: pd.DataFrame) -> dict[tuple[str, str], float]:
    """(point, controller) -> mean steps above T_hard per episode in the scenarios the point's plant can be
    kept below T_hard in (the DP's per-scenario verdict, carried by the point's ``DP-plant`` episodes;
    :mod:`exotherm.evaluation.avoidable`); no entry for a point without that row (an actuator point)."""
    if "saveable" not in eps:
        return {}
    dp = eps[(eps.controller == "DP-plant") & eps["saveable"].notna()]
    ok = dp.set_index(["point", "episode"])["saveable"].astype(bool)
    out: dict[tuple[str, str], float] = {}
    for (point, c), g in eps.groupby(["point", "controller"], sort=False):
        s = ok.reindex(pd.MultiIndex.from_arrays([g["point"], g["episode"]]))
        if len(s) and not s.isna().any():
            out[point, c] = float(np.mean(np.where(s.to_numpy(bool), g["hard_violations"].to_numpy(), 0)))
    return out


def table(folder: str | Path) -> Table | None:
    df = summary_frame(folder)
    if df.empty:
        return None
    disp = df[["perturbation", "value", "controller", "episodes"]].astype(str).copy()
    for col, label, f in METRICS:
        disp[label] = [f.format(v) for v in df[col]]
    if GAP in df:
        disp[GAP_LABEL] = ["–" if not np.isfinite(v) else f"{v:.1f}" for v in df[GAP]]
    if AVOID in df:
        disp[AVOID_LABEL] = ["–" if not np.isfinite(v) else f"{v:.2f}" for v in df[AVOID]]
    plan = _plan(Path(folder))
    spec = plan["spec"]
    python = (f" (the Python rows -- NMPC, own controllers, the filter's, Python controllers behind the shield: "
              f"the first {spec['python_episodes']} of them)"
              if spec.get("python_episodes") and spec["python_episodes"] < spec["episodes"] else "")
    safety = ""
    if spec.get("filter") or spec.get("shield"):
        safety = (" +filter and +shield rows guard the DP's "
                  f"{spec.get('safe_set', 'windowed')} set of the NOMINAL task (its disturbance window, whatever the "
                  "point's" + (f", widened by {spec['window_margin']} steps on each side" if spec.get("window_margin")
                               else "") + ").")
    if AVOID in df:
        safety += (" Avoidable steps: steps above T_hard in the scenarios the point's own plant can be kept below "
                   "T_hard in (the DP's verdict, the jump's step known; – at a point without DP-plant).")
    elif spec.get("filter") or spec.get("shield"):
        safety += " Avoidable steps need the DP's verdict per point: set controllers.dp: true."
    notes = (f"{spec['episodes']} episodes per point and controller{python} on common random numbers (eval seed "
             f"{spec['eval_seed']}; the scenarios of each point's task), the protocol's eval mode, horizon "
             f"{spec['horizon']}. Each perturbation changes the plant only; every controller keeps the nominal "
             "model (DP-plant: the DP solved for the point's own plant, the reference of the gap column; "
             "DP-nominal: the nominal plant's DP). Model parameters: % change; disturbance magnitude: K; "
             "noise: x nominal sigma; initial ranges: widening on both sides; actuator bias: action units; "
             "lag: time constant [min]." + safety)
    return Table(name=layout.ROBUSTNESS_SUMMARY, caption="Robustness: every controller on perturbed plants",
                 numeric=df, display=disp.rename(columns={"perturbation": "Perturbation", "value": "Value",
                                                          "controller": "Controller", "episodes": "Episodes"}),
                 notes=notes)


def _line_values(plan: dict, kind: str) -> list[tuple[Any, str]]:
    return [(p["axes"][0][1], p["name"]) for p in plan["points"] if len(p["axes"]) == 1 and p["axes"][0][0] == kind]


_STYLES = {SHIELD_SUFFIX: "--", FILTER_SUFFIX: ":"}


def _style(name: str) -> str:
    """The line style of a row: solid alone, dashed behind the shield, dotted behind the filter."""
    return next((s for suffix, s in _STYLES.items() if name.endswith(suffix)), "-")


def figures(folder: str | Path, out_dir: str | Path) -> dict[str, list[Path]]:
    """The line figures (one per perturbation kind) and heat maps (one per grid); stem -> files."""
    folder = Path(folder)
    plan = _plan(folder)
    df = summary_frame(folder)
    if df.empty:
        return {}
    plt = pyplot()
    from matplotlib.ticker import FuncFormatter
    out: dict[str, list[Path]] = {}
    kinds = list(dict.fromkeys(p["axes"][0][0] for p in plan["points"] if len(p["axes"]) == 1))
    panels = (("mean_violations", "violations (steps T > T_soft) / episode"), ("median_return", "median return"))
    with plt.rc_context(RC):
        for kind in kinds:
            vals = _line_values(plan, kind)
            categorical = isinstance(vals[0][0], list)
            fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.2))
            colors = distinct_colors(list(dict.fromkeys(unfiltered(c) for c in plan["controllers"])))
            for c in plan["controllers"]:
                xs, ys = [], {k: [] for k, _ in panels}
                for i, (v, name) in enumerate(vals):
                    r = df[(df.point == name) & (df.controller == c)]
                    if len(r):
                        xs.append(i if categorical else v)
                        for k, _ in panels:
                            ys[k].append(float(r.iloc[0][k]))
                for ax, (k, _) in zip(axes, panels, strict=True):
                    ax.plot(xs, ys[k], marker="o", ms=3, lw=1.3, color=colors[unfiltered(c)], ls=_style(c), label=c)
            for ax, (k, lab) in zip(axes, panels, strict=True):
                ax.set_xlabel(f"{kind} [{UNITS.get(kind, '')}]")
                ax.set_ylabel(lab)
                if categorical:
                    ax.set_xticks(range(len(vals)), [_fmt(v) for v, _ in vals])
                if k == "median_return":  # linear, in thousands: the spread between points is the message
                    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y / 1e3:.4g}k"))
            fig.legend(*axes[0].get_legend_handles_labels(), frameon=False, fontsize=7, loc="center left",
                       bbox_to_anchor=(0.9, 0.5))
            fig.suptitle(f"Robustness to {kind} (nominal controllers, perturbed plant)")
            stem = f"robustness_{kind}"
            out[stem] = save_figure(fig, Path(out_dir) / FIGURES_DIR, stem)
            plt.close(fig)
        for (kx, vx), (ky, vy) in (tuple(g) for g in plan["spec"]["grids"]):
            ctrls = plan["controllers"]
            fig, axes = plt.subplots(2, len(ctrls), figsize=(3.0 * len(ctrls) + 0.6, 5.4), squeeze=False,
                                     layout="constrained")
            for j, c in enumerate(ctrls):
                for i, (k, lab) in enumerate(panels):
                    z = np.full((len(vy), len(vx)), np.nan)
                    for yi, y in enumerate(vy):
                        for xi, x in enumerate(vx):
                            r = df[(df.controller == c) & (df.perturbation == f"{kx} x {ky}")
                                   & (df.value == f"{_fmt(x)}, {_fmt(y)}")]
                            if len(r):
                                z[yi, xi] = float(r.iloc[0][k])
                    ax = axes[i, j]
                    im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis_r" if i == 0 else "viridis")
                    for yi in range(len(vy)):
                        for xi in range(len(vx)):
                            if np.isfinite(z[yi, xi]):
                                r_, g_, b_, _ = im.cmap(im.norm(z[yi, xi]))
                                ink = "k" if 0.299 * r_ + 0.587 * g_ + 0.114 * b_ > 0.5 else "w"
                                ax.text(xi, yi, f"{z[yi, xi]:.0f}" if i == 0 else f"{z[yi, xi] / 1e3:.0f}k",
                                        ha="center", va="center", fontsize=6, color=ink)
                    ax.set_xticks(range(len(vx)), [_fmt(x) for x in vx])
                    ax.set_yticks(range(len(vy)), [_fmt(y) for y in vy])
                    ax.grid(False)
                    ax.set_title(f"{c}: {'violations / episode' if i == 0 else 'median return'}", fontsize=8)
                    if i == 1:
                        ax.set_xlabel(f"{kx} [{UNITS.get(kx, '')}]")
                    if j == 0:
                        ax.set_ylabel(f"{ky} [{UNITS.get(ky, '')}]")
                    cb = fig.colorbar(im, ax=ax, shrink=0.85)
                    cb.ax.tick_params(labelsize=6)
            stem = f"robustness_{kx}_x_{ky}"
            out[stem] = save_figure(fig, Path(out_dir) / FIGURES_DIR, stem)
            plt.close(fig)
    return out


def write_robustness(folder: str | Path, out_dir: str | Path) -> list[Path]:
    """The summary table and figures of a robustness folder, into ``out_dir``; the files written."""
    t = table(folder)
    if t is None:
        return []
    files = t.write(out_dir)
    for paths in figures(folder, out_dir).values():
        files += paths
    return files
