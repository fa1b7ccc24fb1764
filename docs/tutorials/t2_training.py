# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
#   exotherm:
#     figures: 2
#     slow: true
# ---

# %% [markdown]
# # 2. Training a safe-RL algorithm and evaluating it by the paper's protocol
#
# `exotherm.experiments.train.train` trains one of the paper's algorithms (PPO, PPOLag, PCPO,
# FOCOPS, P3O, and CPO, CPPOPID) with its Table 3 config (`configs/<ALGO>.yaml`), the seeds of
# one job vmapped in JAX; `exotherm train` is the same function on the command line. Here:
# PPO-Lag, 2 seeds x 2e4 environment steps (4 epochs of 5000 steps) instead of the paper's
# 9 x 6e6, so that it ends in about a minute; the policies it gives are barely trained. The full
# budget is `exotherm reproduce --preset paper` ([Algorithms](../algorithms.md)).

# %%
import io
from pathlib import Path

import pandas as pd
from IPython.display import Image, Markdown, display

from exotherm.experiments.evaluate import evaluate_runs
from exotherm.experiments.train import train
from exotherm.reports import figures, tables
from exotherm.reports.study import load_study


def show(fig):
    """Display a matplotlib figure as a PNG output (exotherm's report figures use the Agg backend)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    display(Image(buf.getvalue()))


out = Path("runs")
runs = train("PPOLag", seeds=[0, 1], out=out, total_steps=2e4, progress=False)
print("\n".join(str(r) for r in runs))

# %% [markdown]
# Each run folder holds `config.yaml` (the resolved config), `progress.csv` (one row per epoch,
# OmniSafe's column names: `Metrics/EpRet`, `Metrics/EpCost`, `Metrics/EpLen`, the Lagrange
# multiplier, ...), `policy.npz` and `done.json`
# ([Evaluation: interface of a run folder](../evaluation.md)).

# %%
progress = pd.read_csv(runs[0] / "progress.csv")
progress[["Train/Epoch", "TotalEnvSteps", "Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen",
          "Metrics/LagrangeMultiplier"]]

# %% [markdown]
# ## The paper's protocol
#
# Section 2.6.6: every seed's deterministic policy (the actor's mean) on the **same** scenarios
# (initial states, disturbance steps, noise drawn from one evaluation seed, 1234), in eval mode
# (jump at a step in 60-80, no early termination at T_hard), 300 steps, and the PI baseline on
# the same scenarios. The paper uses 100 episodes per seed; 20 here.

# %%
summary = evaluate_runs([out], episodes=20, progress=False)
print(summary.summary())
study = load_study(out)
display(Markdown(tables.table5(study).to_markdown()))

# %% [markdown]
# Figure 1 of the paper: the training curves and the final reward-cost trade-off (4 epochs
# only); Figure 2: the closed-loop C_A, T and T_c over the evaluation episodes, PI beside PPO-Lag.

# %%
show(figures.figure1(study))

# %%
show(figures.figure2(study))

# %% [markdown]
# `exotherm report runs/` writes these tables and figures, the rliable statistics and the
# paper's claims as tests into one HTML page; `exotherm reproduce` runs train, evaluate, the
# oracle and the report in one resumable command ([Evaluation](../evaluation.md)).
