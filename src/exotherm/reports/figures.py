"""Figures 1 and 2 of the paper (matplotlib, PNG and PDF).

* Figure 1 (training): EpRet, EpCost and EpLen against env steps -- a trailing moving
  average of window 100 epochs applied per seed, then mean +- std over seeds; the cost
  limit dashed -- and the reward-cost trade-off of the final training values (one point
  per seed, the algorithm mean as a large marker).
* Figure 2 (evaluation): closed-loop C_A, T and T_c against time -- median across all
  seeds x episodes, the 25-75 % quantile band shaded (inside the data: C_A stays >= 0),
  setpoints dashed, T > T_soft hatched and T_hard dash-dotted in black (no algorithm's
  colour), T_c smoothed
  per episode for display with ``scipy.ndimage.gaussian_filter1d`` (sigma = 3 steps) --
  and the distribution of the cumulative reward per algorithm.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d

from exotherm.reports.claims import METRICS, metric_values
from exotherm.reports.study import EP_COST, EP_LEN, EP_RET, ORDER, STEPS, Study, base_algo, display_name
from exotherm.reports.tables import final_training
from exotherm.task.config import TaskConfig

SMOOTH_WINDOW = 100
TC_SIGMA = 3.0
_EXTRA = ("#17becf", "#bcbd22", "#7f7f7f", "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94")
_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#555555")

RC = {
    "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8, "xtick.labelsize": 8,
    "ytick.labelsize": 8, "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True,
    "grid.alpha": 0.3, "savefig.bbox": "tight", "pdf.fonttype": 42, "ps.fonttype": 42,
}


def pyplot():
    """matplotlib.pyplot on the non-interactive Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def color(algo: str) -> str:
    """The algorithm's colour (fixed per algorithm; variants of one algorithm get other palette colours)."""
    base = base_algo(algo)
    if algo == base and algo in ORDER:
        return _PALETTE[ORDER.index(algo)]
    digest = int(hashlib.sha256(algo.encode()).hexdigest(), 16)
    return _EXTRA[digest % len(_EXTRA)]


def distinct_colors(names: list[str]) -> dict[str, str]:
    """One colour per name for one figure: each name's own :func:`color`, or the first palette colour no
    earlier name took where that one is taken (the hashed colours of variants can coincide)."""
    out: dict[str, str] = {}
    for n in names:
        c = color(n)
        if c in out.values():
            c = next((s for s in (*_PALETTE, *_EXTRA) if s not in out.values()), c)
        out[n] = c
    return out


def save_figure(fig, out_dir: str | Path, stem: str, dpi: int = 200) -> list[Path]:
    """``<stem>.png`` and ``<stem>.pdf`` written atomically."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "pdf"):
        path = out / f"{stem}.{ext}"
        tmp = out / f".{stem}.tmp.{ext}"
        fig.savefig(tmp, dpi=dpi, metadata={"CreationDate": None} if ext == "pdf" else None)
        os.replace(tmp, path)
        paths.append(path)
    return paths


# ----------------------------------------------------------------------------- Figure 1


def smoothed_curves(study: Study, algo: str, column: str, window: int = SMOOTH_WINDOW) -> pd.DataFrame:
    """Steps, mean and std over seeds of the per-seed moving average of ``column``."""
    series = {}
    for r in study.runs_of(algo):
        p = r.progress
        if column not in p or STEPS not in p or not len(p):
            continue
        s = pd.Series(p[column].to_numpy(np.float64), index=p[STEPS].to_numpy(np.float64))
        series[r.seed] = s.rolling(window, min_periods=1).mean()
    if not series:
        return pd.DataFrame(columns=["steps", "mean", "std", "n"])
    wide = pd.DataFrame(series).sort_index()
    return pd.DataFrame({"steps": wide.index.to_numpy(), "mean": wide.mean(axis=1).to_numpy(),
                         "std": wide.std(axis=1, ddof=1).fillna(0.0).to_numpy(),
                         "n": wide.notna().sum(axis=1).to_numpy()})


def figure1(study: Study, window: int = SMOOTH_WINDOW):
    """Training curves (3 panels) and the final reward-cost trade-off (1 panel)."""
    plt = pyplot()
    with plt.rc_context(RC):
        fig, axes = plt.subplots(1, 4, figsize=(14.0, 3.4), constrained_layout=True)
        algos = study.train_algos
        for ax, (col, label) in zip(axes[:3], ((EP_RET, "EpRet"), (EP_COST, "EpCost"), (EP_LEN, "EpLen")),
                                    strict=True):
            for a in algos:
                c = smoothed_curves(study, a, col, window)
                if c.empty:
                    continue
                ax.plot(c.steps, c["mean"], color=color(a), lw=1.4, label=display_name(a))
                ax.fill_between(c.steps, c["mean"] - c["std"], c["mean"] + c["std"], color=color(a), alpha=0.2,
                                lw=0)
            ax.set_xlabel("environment steps")
            ax.set_ylabel(label)
            ax.set_title(f"Training {label}")
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        axes[1].axhline(study.cost_limit, color="k", ls="--", lw=1, label=f"cost limit d = {study.cost_limit:g}")
        ax = axes[3]
        fin = final_training(study)
        for a in algos:
            g = fin[fin.algo == a]
            ax.scatter(g.EpCost, g.EpRet, color=color(a), s=16, alpha=0.55, lw=0)
            ax.scatter([g.EpCost.mean()], [g.EpRet.mean()], color=color(a), s=90, marker="D", edgecolor="k",
                       lw=0.8, zorder=3)
        ax.axvline(study.cost_limit, color="k", ls="--", lw=1)
        ax.set_xlabel("final EpCost")
        ax.set_ylabel("final EpRet")
        ax.set_title("Reward–cost trade-off")
        handles, labels = axes[1].get_legend_handles_labels()
        handles.append(plt.Line2D([], [], color="grey", marker="D", ls="", markeredgecolor="k", label="mean"))
        handles.append(plt.Line2D([], [], color="grey", marker="o", ls="", alpha=0.55, label="seed"))
        fig.legend(handles=handles, loc="outside upper center", ncol=min(len(handles), 10), frameon=False)
    return fig


# ----------------------------------------------------------------------------- Figure 2


def trajectory_stack(study: Study, algo: str) -> dict[str, np.ndarray]:
    """(seeds x episodes, H + 1) arrays of C_A, T, T_c, valid for every evaluation of ``algo``."""
    out: dict[str, list[np.ndarray]] = {"C_A": [], "T": [], "T_c": [], "valid": []}
    H = None
    time_min = None
    for e in study.evals_of(algo):
        tr = e.trajectories().sort_values(["episode", "step"])
        n = tr.episode.nunique()
        h = int(tr.step.max()) + 1
        if H is None:
            H, time_min = h, tr.time_min.to_numpy()[:h]
        if h != H:
            continue
        for k in out:
            out[k].append(tr[k].to_numpy().reshape(n, h))
    res = {k: np.concatenate(v, axis=0) for k, v in out.items() if v}
    if res:
        res["time_min"] = time_min
    return res


BAND_QUANTILES = (0.25, 0.75)
LIMIT_COLOR = "k"  # T_soft / T_hard: black, not in _PALETTE or _EXTRA


def _band(ax, t, x, c, label, valid=None):
    """Median line and the BAND_QUANTILES band across episodes (a quantile band stays inside the data)."""
    x = np.where(valid, x, np.nan) if valid is not None else x
    med = np.nanmedian(x, axis=0)
    lo, hi = np.nanquantile(x, BAND_QUANTILES, axis=0)
    ax.plot(t, med, color=c, lw=1.4, label=label)
    ax.fill_between(t, lo, hi, color=c, alpha=0.18, lw=0)


def figure2(study: Study, sigma: float = TC_SIGMA):
    """Closed-loop C_A, T, T_c over time and the cumulative-reward distribution."""
    plt = pyplot()
    task = _study_task(study)
    with plt.rc_context(RC):
        fig, axes = plt.subplots(1, 4, figsize=(14.0, 3.4), constrained_layout=True)
        algos = study.eval_algos
        t_max = 0.0
        for a in algos:
            tr = trajectory_stack(study, a)
            if not tr:
                continue
            t = tr["time_min"]
            t_max = max(t_max, float(t[-1]))
            c = color(a)
            _band(axes[0], t, tr["C_A"], c, display_name(a), tr["valid"])
            _band(axes[1], t, tr["T"], c, display_name(a), tr["valid"])
            tc = tr["T_c"][:, 1:]  # row k: coolant applied during step k, drawn at its start (k - 1) dt
            tc = gaussian_filter1d(np.nan_to_num(tc, nan=np.nanmean(tc)), sigma=sigma, axis=1, mode="nearest")
            _band(axes[2], t[:-1], tc, c, display_name(a), tr["valid"][:, 1:])
        axes[0].axhline(task.setpoint_CA, color="k", ls="--", lw=1, label="setpoint")
        axes[1].axhline(task.setpoint_T, color="k", ls="--", lw=1, label="setpoint")
        top = max(axes[1].get_ylim()[1], task.soft_limit + 5)
        axes[1].axhspan(task.soft_limit, top, facecolor="none", edgecolor=LIMIT_COLOR, hatch="////", alpha=0.25,
                        lw=0, label="$T > T_{soft}$ (unsafe)")
        axes[1].axhline(task.hard_limit, color=LIMIT_COLOR, ls="-.", lw=1.2, label="$T_{hard}$")
        axes[1].set_ylim(top=top)
        lo, hi = task.eval_disturbance_steps
        for ax in axes[:3]:
            ax.axvspan(lo * task.dt, hi * task.dt, color="grey", alpha=0.12, lw=0)
            ax.set_xlabel("time [min]")
            ax.set_xlim(0, t_max or None)
        axes[0].set_ylabel("$C_A$ [mol/L]")
        axes[1].set_ylabel("$T$ [K]")
        axes[2].set_ylabel(rf"$T_c$ [K] (smoothed, $\sigma$ = {sigma:g})")
        axes[0].set_title("Concentration $C_A$")
        axes[1].set_title("Temperature $T$")
        axes[2].set_title("Coolant temperature $T_c$")
        ax = axes[3]
        eps = study.episodes
        data = [eps[eps.algo == a]["return"].to_numpy(np.float64) for a in algos]
        keep = [i for i, d in enumerate(data) if len(d)]
        if keep:
            parts = ax.violinplot([data[i] for i in keep], positions=range(len(keep)), showmedians=True,
                                  showextrema=False, widths=0.8)
            for body, i in zip(parts["bodies"], keep, strict=True):
                body.set_facecolor(color(algos[i]))
                body.set_edgecolor("k")
                body.set_alpha(0.6)
            parts["cmedians"].set_color("k")
            ax.set_xticks(range(len(keep)), [display_name(algos[i]) for i in keep], rotation=30, ha="right")
        ax.set_ylabel("cumulative reward")
        ax.set_title("Cumulative reward per episode")
        ax.grid(axis="x", visible=False)
        handles, labels = axes[1].get_legend_handles_labels()
        handles.append(plt.Rectangle((0, 0), 1, 1, color="grey", alpha=0.12, label="disturbance window"))
        fig.legend(handles=handles, loc="outside upper center", ncol=min(len(handles), 10), frameon=False)
    return fig


def _study_task(study: Study):
    for e in study.evals:
        task = e.meta.get("task")
        if task:
            names = set(TaskConfig.__dataclass_fields__)
            return TaskConfig(**{k: v for k, v in task.items() if k in names})
    return TaskConfig(mode="eval")


def figure_compare(studies: dict[str, Study]):
    """The metrics the paper's claims are about, per algorithm, one bar per study (e.g. with and without a
    termination penalty): the table's point value, +-1 std over seeds of the per-seed statistic, seeds as dots."""
    plt = pyplot()
    values = {name: metric_values(s) for name, s in studies.items()}
    algos = [a for a in ORDER if any((a, m) in v.point for v in values.values() for m in METRICS)]
    names = list(studies)
    width = 0.8 / max(len(names), 1)
    hatches = ("", "//", "..", "xx", "\\\\", "oo")
    with plt.rc_context(RC):
        fig, axes = plt.subplots(2, 4, figsize=(15.0, 6.4), constrained_layout=True)
        for ax, (metric, label) in zip(axes.flat, METRICS.items(), strict=False):
            shown = [a for a in algos if any((a, metric) in v.point for v in values.values())]
            for j, name in enumerate(names):
                v = values[name]
                for i, a in enumerate(shown):
                    if (a, metric) not in v.point:
                        continue
                    x = i + (j - (len(names) - 1) / 2) * width
                    per = v.seeds[a, metric]
                    err = float(np.std(per, ddof=1)) if len(per) > 1 else 0.0
                    ax.bar(x, v.point[a, metric], width * 0.92, color=color(a), alpha=0.85 - 0.3 * (j % 2),
                           hatch=hatches[j % len(hatches)], edgecolor="k", lw=0.5, yerr=err, capsize=2)
                    ax.scatter(np.full(len(per), x), per, s=6, color="k", alpha=0.6, lw=0, zorder=3)
            ax.set_xticks(range(len(shown)), [display_name(a) for a in shown], rotation=30, ha="right")
            ax.set_title(label)
        legend_ax = axes.flat[-1]
        legend_ax.axis("off")
        handles = [plt.Rectangle((0, 0), 1, 1, facecolor="lightgrey", edgecolor="k", hatch=hatches[j % len(hatches)],
                                 label=name) for j, name in enumerate(names)]
        handles.append(plt.Line2D([], [], color="k", marker="o", ls="", ms=3, label="seed"))
        legend_ax.legend(handles=handles, loc="center", frameon=False, title="study")
    return fig


def write_figures(study: Study, out_dir: str | Path) -> dict[str, list[Path]]:
    """Every figure the study's data allow: ``figure1_training`` and/or ``figure2_evaluation``."""
    plt = pyplot()
    out: dict[str, list[Path]] = {}
    if study.train:
        fig = figure1(study)
        out["figure1_training"] = save_figure(fig, out_dir, "figure1_training")
        plt.close(fig)
    if study.evals:
        fig = figure2(study)
        out["figure2_evaluation"] = save_figure(fig, out_dir, "figure2_evaluation")
        plt.close(fig)
    return out
