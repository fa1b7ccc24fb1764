"""The reward-cost frontier of the DP oracle as a figure, with the algorithms placed against it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from exotherm.oracle import frontier
from exotherm.reports.figures import RC, _plt, color


def figure_frontier(frontiers: Mapping[str, Sequence[frontier.FrontierPoint]], cost_limit: float | None = None,
                    algos: Mapping[str, Mapping[str, Sequence[tuple[float, float]]]] | None = None):
    """One panel per mode: the hull of (E[C], E[R]) (mixtures on the segments), the lambda-policies as
    dots, the cost limit dashed; ``algos[mode][name]`` = per-seed (cost, reward) pairs, mean as a large marker."""
    plt = _plt()
    with plt.rc_context(RC):
        fig, axes = plt.subplots(1, len(frontiers), figsize=(5.2 * len(frontiers), 3.9), squeeze=False)
        for ax, (mode, pts) in zip(axes[0], frontiers.items(), strict=True):
            h = frontier.hull(pts)
            ax.plot([p.expected_cost for p in h], [p.expected_reward for p in h], "-", color="k", lw=1.5,
                    label="DP frontier (mixtures between dots)")
            ax.plot([p.expected_cost for p in pts], [p.expected_reward for p in pts], "o", color="k", ms=3.5)
            if cost_limit is not None:
                ax.axvline(cost_limit, ls="--", color="#777777", lw=1, label=f"cost limit d = {cost_limit:g}")
            for name, seeds in ((algos or {}).get(mode) or {}).items():
                c = color(name)
                xs, ys = [s[0] for s in seeds], [s[1] for s in seeds]
                ax.plot(xs, ys, ".", color=c, alpha=0.5)
                ax.plot([sum(xs) / len(xs)], [sum(ys) / len(ys)], "D", color=c, ms=7, mec="k", label=name)
            ax.set_xscale("symlog", linthresh=10.0)
            ax.set_yscale("symlog", linthresh=1e3)
            ax.set_xlabel("expected episode cost E[C]")
            ax.set_ylabel("expected episode reward E[R]")
            ax.set_title(f"{mode} mode: what any policy can achieve")
            ax.legend(loc="lower right")
        fig.tight_layout()
    return fig
