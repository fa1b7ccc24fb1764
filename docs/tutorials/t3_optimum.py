# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
#   exotherm:
#     figures: 1
#     slow: true
# ---

# %% [markdown]
# # 3. The optimum: the DP frontier and where controllers sit against it
#
# The reactor has two states, so the task's optimum can be computed instead of guessed:
# `exotherm oracle` solves the finite-horizon MDP by dynamic programming on a (C_A, T) grid, for
# the expected reward, the expected cost, and E[R - lambda C] for a sweep of multipliers lambda.
# The (E[C], E[R]) pairs of those policies trace the **frontier**: no policy of the task, however
# trained, lies above it (up to the grid error). The DP policy sees the true state, the time and
# whether the jump has happened, so it bounds the RL agents, which see less
# ([The exact optimum](../oracle.md)).
#
# Here the eval-mode task (the protocol's: jump at a step in 60-80, no termination at T_hard) on a
# coarse grid (21 C_A points, 2 K, 11 actions, 4 multipliers) so that it solves in about a
# minute; `exotherm oracle --mode eval` uses 61 points, 0.5 K, 41 actions and 25 multipliers.

# %%
import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import Image, display

import exotherm
from exotherm.experiments.evaluate import dp_policies, evaluate_baseline, evaluate_oracle
from exotherm.experiments.oracle import run_oracle
from exotherm.oracle.grid import Resolution
from exotherm.reports.frontier import algo_points, distances, figure_frontier, points_of
from exotherm.reports.study import load_study


def show(fig):
    """Display a matplotlib figure as a PNG output (exotherm's report figures use the Agg backend)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    display(Image(buf.getvalue()))


coarse = Resolution(n_ca=21, dT=2.0, dT_hot=6.0, n_actions=11)
result = run_oracle("lagrangian", "eval", "oracle/eval", lambdas=(1.0, 10.0, 100.0, 1000.0),
                    resolution=coarse, rollouts=0)
pd.DataFrame([{"lambda": p.lam, "E[C]": p.expected_cost, "E[R]": p.expected_reward} for p in result.points])

# %% [markdown]
# The first row is the cost-optimal policy (no lambda), the second the reward-optimal one
# (lambda = 0). In eval mode the frontier is almost a point: its cost, about 2 300 per episode,
# comes from the scenarios in which the jump lands where no controller can keep T below T_soft,
# and lowering it further costs reward steeply. The repository keeps the default grid's
# frontier (`docs/results/oracle/eval/`); the coarse grid's values differ from it by its grid
# error:

# %%
committed = Path(exotherm.__file__).resolve().parents[2] / "docs/results/oracle/eval/summary.json"
full = json.loads(committed.read_text()) if committed.is_file() else None
if full is not None:
    best = max(points_of(full), key=lambda p: p.expected_reward)
    mine = max(result.points, key=lambda p: p.expected_reward)
    print(f"max E[R]: default grid {best.expected_reward:.0f} (E[C] {best.expected_cost:.0f}), "
          f"coarse grid {mine.expected_reward:.0f} (E[C] {mine.expected_cost:.0f})")

# %% [markdown]
# ## Controllers on the protocol's scenarios, against the frontier
#
# `evaluate_oracle` runs the DP's policies as controllers on the protocol's scenarios (eval
# seed 1234; 20 episodes here, 100 in the paper's protocol): `DP-reward` and `DP-cost` on the
# true state, `DP-reward-obs` on the noisy measurement with its own clock and jump detector
# (each compiles its rollout for about 15 s; here `DP-reward` only, through `policies=`).
# `evaluate_baseline` adds the PI on the same scenarios. The frontier figure of the report
# places each controller's mean (E[C], E[R]) on the frontier.

# %%
model, task = exotherm.CSTRParams(), exotherm.TaskConfig(mode="eval")
dp = dp_policies("oracle/eval", model, task)
evaluate_oracle("oracle/eval", "runs", episodes=20, progress=False, policies={"DP-reward": dp["DP-reward"]})
evaluate_baseline(Path("runs"), model, task, episodes=20, eval_seed=1234, horizon=300)
study = load_study("runs")
points = algo_points(study, "eval")
show(figure_frontier({"eval": result.points}, algos={"eval": points}))

rows = []
for algo, seeds in points.items():
    cost, reward = np.mean([s[0] for s in seeds]), np.mean([s[1] for s in seeds])
    d = distances(result.points, cost, reward)
    rows.append({"controller": algo, "E[C]": cost, "E[R]": reward, "frontier E[R] at E[C]": d["frontier_reward"],
                 "reward lost": d["reward_lost"], "gap [%]": d["gap_pct"]})
pd.DataFrame(rows).round(1)

# %% [markdown]
# The DP's controller sits on the frontier up to the sampling error of 20 episodes (the
# frontier is an expectation over the initial-state distribution; these are 20 draws of it) and
# the grid error; the PI loses reward and pays more cost. A negative reward lost is within those
# errors.
#
# ## Every controller of the study
#
# The study's evaluations of the paper's algorithms (100 episodes per seed, the default grid)
# against the same optimum are committed in `docs/results/optimum-gap/` (its `table_frontier`,
# [Findings](../findings.md)); the rows of the paper's task without a filter or shield, best first:

# %%
gap = Path(exotherm.__file__).resolve().parents[2] / "docs/results/optimum-gap/table_frontier.csv"
if gap.is_file():
    t = pd.read_csv(gap)
    plain = t[~t.algo.str.contains(r"\+|scale|enabled=True", regex=True)]
    display(plain[["algo", "seeds", "cost", "reward", "gap_dp_same_pct", "avoidable_per_episode"]]
            .sort_values("gap_dp_same_pct").reset_index(drop=True))

# %% [markdown]
# `gap_dp_same_pct` is the reward lost against `DP-reward` on the same scenarios in % of its
# reward; `avoidable_per_episode` the steps above T_hard in scenarios that the DP keeps below it.
# `exotherm reproduce` computes both frontiers (train and eval mode) and writes this table and
# the frontier figure into every report.
