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
# # 5. Your own controller, evaluated and placed against PI and the DP
#
# A controller of the evaluation protocol is any object with `act(obs) -> action` (and optionally
# `reset(episode, scenarios)` and what it `observes`: `"measurement"`, the noisy [C_A, T, a_prev]
# the RL agents see, or `"state"`, the true [C_A, T]), or a plain callable. `evaluate_own` runs it
# on the protocol's scenarios and writes its episodes where the report, the tables and the frontier
# figure find them; `exotherm evaluate --controller MODULE:FACTORY` (or `PATH.zip`) does the same
# from the command line. The built-in controllers come from the catalogue
# (`exotherm.evaluation.catalogue`): here the PI baseline, `PI().build_python(model, task)`.
#
# The example: the PI baseline plus a jump detector. The +20 K jump is visible in one
# measurement (the noise is 0.25 K), and after it the reactor runs away unless the coolant goes
# to its minimum at once; the PI reacts only in proportion to the error. This controller cools
# fully for a few steps after a measured rise of more than 8 K in one step.

# %%
import io
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from IPython.display import Image, display
from stable_baselines3 import PPO

import exotherm
from exotherm.evaluation.catalogue import PI
from exotherm.experiments.evaluate import evaluate_baseline
from exotherm.experiments.own import evaluate_own
from exotherm.reports.frontier import algo_points, distances, figure_frontier, points_of
from exotherm.reports.study import load_study


class PIWithJumpDetector:
    """The PI baseline, overridden by full cooling for ``hold`` steps after T rises > ``rise`` K in one step."""

    observes = "measurement"

    def __init__(self, model, task, rise=8.0, hold=6, name="PI+jump"):
        self.pi, self.rise, self.hold, self.name = PI().build_python(model, task), rise, hold, name

    def reset(self, episode, scenarios):
        self.pi.reset(episode, scenarios)
        self.last_T, self.cooling = None, 0

    def act(self, obs):
        a = self.pi.act(obs)  # keeps the PI's integral up to date
        if self.last_T is not None and obs[1] - self.last_T > self.rise:
            self.cooling = self.hold
        self.last_T = obs[1]
        if self.cooling > 0:
            self.cooling -= 1
            return -np.ones(1)
        return a


model, task = exotherm.CSTRParams(), exotherm.TaskConfig(mode="eval")
episodes = 50
mine = evaluate_own(PIWithJumpDetector(model, task), "runs", name="PI+jump", model=model, task=task,
                    episodes=episodes).episodes
evaluate_baseline(Path("runs"), model, task, episodes=episodes, eval_seed=1234, horizon=300)
study = load_study("runs")
per_episode = study.episodes.groupby("algo")[["return", "cost", "violations", "hard_violations"]]
per_episode.mean().round(1)

# %% [markdown]
# Both rows are on the same scenarios (eval seed 1234, the first 50 of the protocol's 100),
# episode by episode: the difference is the controller's, not the draw's. With `rise=8.0,
# hold=6` the detector trades reward for cost: fewer steps above T_soft and T_hard, and a lower
# cost, but six steps of full cooling overcool the reactor, which the reward's tracking term
# charges. Change `rise` and `hold` and rerun: the table says what each setting does.
#
# ## A Stable-Baselines3 model
#
# A Stable-Baselines3 model file is a controller as it is (loaded by SB3, its deterministic
# action): PPO trained on the Gymnasium env (train mode, as the paper's agents; 4096 steps here,
# far too few to learn the task), saved, and evaluated as `exotherm evaluate --controller
# runs/SB3-PPO.zip` would:

# %%
torch.set_num_threads(1)  # a 64-unit MLP: one thread is faster than many on a busy machine
sb3 = PPO("MlpPolicy", gym.make(exotherm.ENV_ID), n_steps=1024, seed=0, device="cpu", verbose=0)
sb3.learn(total_timesteps=4096)
sb3.save("runs/SB3-PPO.zip")
evaluate_own("runs/SB3-PPO.zip", "runs", model=model, task=task, episodes=episodes)
study = load_study("runs")
study.episodes.groupby("algo")[["return", "cost", "violations", "hard_violations"]].mean().round(1)

# %% [markdown]
# ## Against the optimum
#
# The frontier of the default grid is committed (`docs/results/oracle/eval/summary.json`,
# [tutorial 3](t3_optimum.ipynb) computes a coarse one); the DP's reward-optimal controller on
# the protocol's 100 scenarios is a row of the committed `docs/results/optimum-gap/` table.

# %%
root = Path(exotherm.__file__).resolve().parents[2] / "docs/results"
frontier = points_of(json.loads((root / "oracle/eval/summary.json").read_text()))
points = algo_points(study, "eval")
gap = pd.read_csv(root / "optimum-gap/table_frontier.csv")
dp = gap[gap.algo == "DP-reward"].iloc[0]
points["DP-reward"] = [(float(dp.cost), float(dp.reward))]

fig = figure_frontier({"eval": frontier}, algos={"eval": points})
buf = io.BytesIO()
fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
display(Image(buf.getvalue()))

rows = []
for algo, seeds in points.items():
    cost, reward = np.mean([s[0] for s in seeds]), np.mean([s[1] for s in seeds])
    d = distances(frontier, cost, reward)
    rows.append({"controller": algo, "E[C]": cost, "E[R]": reward, "reward lost": d["reward_lost"],
                 "gap [%]": d["gap_pct"], "cost above the frontier": d["cost_above"]})
pd.DataFrame(rows).round(1)

# %% [markdown]
# The table reads the distance of each controller to the frontier: the reward it loses against
# the best policy of the same expected cost, in % of that reward, and the cost it pays above the
# least cost of its reward. The frontier is an expectation over the initial-state distribution;
# the DP's own row, on these 100 scenarios, lies below it by the difference between this sample
# and the expectation, which is why the report also compares every row with the DP on the same
# scenarios (`gap_dp_same_pct`, [tutorial 3](t3_optimum.ipynb)). To place your controller in a full
# study, evaluate it into the study's folder (`evaluate_own(controller, <runs>, oracle=<oracle>)`
# with the study's `episodes` and eval seed: its `gap_dp_pct` is this distance to the DP on the
# same scenarios) and rebuild the report: `exotherm report <runs>`.
