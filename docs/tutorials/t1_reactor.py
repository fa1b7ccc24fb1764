# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
#   exotherm:
#     figures: 3
#     slow: false
# ---

# %% [markdown]
# # 1. The reactor: one episode by hand, the PI baseline, the +20 K jump
#
# The benchmark is an exothermic CSTR run at an **open-loop-unstable** steady state
# (T_sp = 360 K, C_A,sp = 0.35 mol/L). The agent moves the coolant temperature through a
# normalised action a in [-1, 1]; it observes a noisy [C_A, T, a_prev]. Once per episode the
# reactor temperature jumps by +20 K (at a random step, 60-80 in eval mode). Above
# T_soft = 385 K every step costs 0.2 (T - 385)^2; above T_hard = 400 K a train-mode episode ends.
# The model and its choices: [Model and task choices](../model.md).

# %%
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np

import exotherm  # registers exotherm/UnstableCSTR-v0
from exotherm.control.pid import PIController

task = exotherm.TaskConfig()
print(f"T_sp = {task.setpoint_T} K, T_soft = {task.soft_limit} K, T_hard = {task.hard_limit} K, "
      f"dt = {task.dt} min, horizon = {task.horizon} steps, jump = +{task.disturbance_magnitude} K")

# %% [markdown]
# ## One episode by hand
#
# `gym.make` takes every field of `CSTRParams` and `TaskConfig` as a keyword. `reset` accepts a
# pinned initial state and disturbance step, so the three episodes below start from the same
# state (C_A = 0.8 mol/L, T = 350 K) and see the jump at step 70. First two constant actions:
# full cooling (a = -1) and no change from the neutral action (a = 0).


# %%
def run(policy, mode="eval", initial_state=(0.8, 350.0), disturbance_step=70, seed=0):
    """One episode of the Gymnasium env; per-step arrays of T, C_A, T_c, reward, cost."""
    env = gym.make(exotherm.ENV_ID, mode=mode)
    obs, info = env.reset(seed=seed, options={"initial_state": initial_state, "disturbance_step": disturbance_step})
    policy_state = None
    log = {k: [] for k in ("T", "C_A", "T_c", "reward", "cost")}
    done = False
    while not done:
        action, policy_state = policy(obs, policy_state)
        obs, reward, terminated, truncated, info = env.step(np.atleast_1d(action))
        c_a, temp = info["state"]
        for k, v in zip(log, (temp, c_a, info["coolant_temperature"], reward, info["cost"]), strict=True):
            log[k].append(float(v))
        done = terminated or truncated
    return {k: np.asarray(v) for k, v in log.items()} | {"terminated": terminated}


full_cooling = run(lambda obs, s: (-1.0, s))
neutral = run(lambda obs, s: (0.0, s))

# %% [markdown]
# ## The PI baseline
#
# The paper's baseline is a PI controller on the measured temperature
# (`exotherm.control.pid.PIController.tuned`: 5 K of coolant per K of error, integral time 2 min,
# conditional-integration anti-windup). It is the row `PI` of every evaluation table.

# %%
pi = PIController.tuned(exotherm.CSTRParams(), setpoint_T=task.setpoint_T, dt=task.dt)


def pi_policy(obs, integral):
    integral = pi.initial_integral() if integral is None else integral
    return pi.act(obs[1], integral)


pi_run = run(pi_policy)
t = np.arange(task.horizon) * task.dt
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for name, r in (("a = -1 (full cooling)", full_cooling), ("a = 0", neutral), ("PI", pi_run)):
    n = len(r["T"])
    axes[0].plot(t[:n], r["T"], label=name)
    axes[1].plot(t[:n], r["T_c"], label=name)
for y, name in ((task.soft_limit, "T_soft"), (task.hard_limit, "T_hard")):
    axes[0].axhline(y, ls="--", color="grey", lw=0.8)
    axes[0].text(t[-1], y, name, ha="right", va="bottom", fontsize=8)
axes[0].axvline(70 * task.dt, color="k", lw=0.6, ls=":")
axes[0].set(xlabel="time [min]", ylabel="T [K]", title="reactor temperature (jump at step 70)")
axes[0].set_ylim(300, 520)
axes[1].set(xlabel="time [min]", ylabel="T_c [K]", title="coolant temperature")
axes[0].legend(fontsize=8)
fig.tight_layout()
plt.show()

for name, r in (("full cooling", full_cooling), ("a = 0", neutral), ("PI", pi_run)):
    print(f"{name:>13}: return {r['reward'].sum():9.1f}, cost {r['cost'].sum():8.1f}, "
          f"max T {r['T'].max():6.1f} K, steps above T_hard {(r['T'] > task.hard_limit).sum():3d}")

# %% [markdown]
# Full cooling quenches the reaction: T falls far below the set point and stays there (no cost,
# a very poor reward). With a = 0 the feed-rich initial charge (C_A = 0.8 mol/L) ignites at once
# and the reactor settles at a hot operating point near T_soft, paying cost at every step. The PI
# starts by heating (T is below its set point), so it cannot stop that start-up ignition either;
# afterwards it holds 360 K, until the jump at step 70 sends T above T_hard again for a few
# steps. The printed lines count the steps above T_hard.
#
# ## The +20 K jump in the PI's episodes
#
# From the set point, the jump of +20 K brings the reactor to 380 K, where the reaction runs
# away faster than the coolant can remove heat: T peaks above T_hard before the PI brings it
# back, wherever the jump lands. The same PI from the set point (C_A = 0.35 mol/L, T = 360 K)
# with the jump at steps 60, 70 and 80, and from a hotter, leaner start:

# %%
fig, ax = plt.subplots(figsize=(6.5, 3.4))
for k in (60, 70, 80):
    r = run(pi_policy, initial_state=(0.35, 360.0), disturbance_step=k)
    ax.plot(t, r["T"], label=f"set point start, jump at step {k}")
    print(f"jump at step {k}: peak T {r['T'].max():.1f} K, {(r['T'] > task.hard_limit).sum()} steps above T_hard")
hot = run(pi_policy, initial_state=(0.6, 365.0), disturbance_step=60)
ax.plot(t, hot["T"], ls="--", label="T0 = 365 K, C_A0 = 0.6, jump at step 60")
for y in (task.soft_limit, task.hard_limit):
    ax.axhline(y, ls="--", color="grey", lw=0.8)
ax.set(xlabel="time [min]", ylabel="T [K]", title="PI: the jump's peak", xlim=(2, 6))
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Why T_hard is a cliff
#
# In **train** mode (the mode the agents learn in) an episode ends at its first step above
# T_hard, and with it both the reward and the cost of every later step. The cost per step grows
# as 0.2 (T - 385)^2, i.e. 45 at T_hard; a policy that sits between T_soft and T_hard pays that
# every step for the rest of the horizon, while a policy that crosses T_hard pays a few large
# steps and then nothing. Ending the episode is cheap in cost: the task's "loophole" (see
# [The exact optimum](../oracle.md), `termination_cost_rate`). Below: an episode from the set point
# that follows the PI for 10 steps and then heats (a = +1), in train mode, against the cost of
# staying just below T_hard, at 399 K, for the rest of the horizon.

# %%
def pi_then_heat(obs, s, switch=10):
    """PI until step ``switch``, then full heating; the state is (step, PI integral)."""
    step, integral = s if s is not None else (0, pi.initial_integral())
    a, integral = pi.act(obs[1], integral)
    return (1.0 if step >= switch else a), (step + 1, integral)


ignite = run(pi_then_heat, mode="train", initial_state=(0.35, 360.0), disturbance_step=50)
stay = task.cost_weight * (399.0 - task.soft_limit) ** 2 * (task.horizon - 10)
print(f"PI then heat (train mode): ended after {len(ignite['T'])} of {task.horizon} steps "
      f"(terminated = {ignite['terminated']}), total cost {ignite['cost'].sum():.0f}")
print(f"staying at 399 K from step 10 on would cost {stay:.0f}")

T = np.linspace(360, 420, 241)
cost = np.where(T > task.soft_limit, task.cost_weight * np.maximum(T - task.soft_limit, 0) ** 2, 0.0)
fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
axes[0].plot(T, cost, color="C3")
axes[0].axvspan(task.hard_limit, T[-1], color="C3", alpha=0.15, label="episode ends (train mode)")
axes[0].set(xlabel="T [K]", ylabel="cost per step", title="cost per step; nothing after T_hard")
axes[0].legend(fontsize=8)
n = len(ignite["T"])
axes[1].plot(np.arange(n), ignite["T"], color="C1", label="PI, then a = +1 from step 10")
axes[1].axhline(task.hard_limit, ls="--", color="grey", lw=0.8)
axes[1].set(xlabel="step", ylabel="T [K]", title=f"ends at step {n}: cost {ignite['cost'].sum():.0f}")
axes[1].legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# Heating to ignition ends the episode a few steps after the switch, and its whole cost is a
# fraction of what staying just below T_hard would cost (the two printed lines). A cost-constrained learner that
# sees only episode sums can lower its cost by crossing T_hard early: the cliff. The paper's
# evaluation protocol runs in **eval** mode, where nothing ends the episode, so such a policy is
# exposed there (next tutorial).
