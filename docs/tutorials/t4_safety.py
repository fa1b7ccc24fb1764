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
# # 4. Safety: the predictive filter and the shield behind a policy that always heats
#
# Two safety layers can sit behind any policy ([NMPC and the safety filter](../control.md)):
#
# - the **predictive safety filter** (`exotherm.safety.filter`): at every step a small
#   NLP (CasADi + IPOPT) finds the action closest to the policy's whose predicted trajectory stays
#   inside a safe set, and a backup plan that keeps it there, whatever step the jump comes at;
# - the **shield** (`exotherm.safety.shield`): a table, computed by the DP, of the largest
#   action from which every successor stays in the DP's robust viability set; a pure JAX
#   function, cheap enough to run inside training (`shield_cfgs`).
#
# Both use the DP's robust viability set: the states from which T_hard can be avoided whatever
# step the jump comes at (`exotherm.oracle.viability`). Here on a coarse grid (the default grid
# takes minutes; both are cached on disk, `~/.cache/exotherm/oracle`). The worst policy to
# protect: one that always heats, a = +1.

# %%
import io

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import Image, display

import exotherm
from exotherm.evaluation.controllers import from_act, shielded
from exotherm.evaluation.protocol import rollout, rows_metrics
from exotherm.evaluation.scenarios import eval_task, make_scenarios
from exotherm.oracle.grid import Resolution
from exotherm.safety.filter import FilteredController, make_safety_filter
from exotherm.safety.shield import Shield, build_shield

model = exotherm.CSTRParams()
task = eval_task(exotherm.TaskConfig(mode="eval"))
coarse = Resolution(n_ca=21, dT=2.0, dT_hot=6.0, n_actions=11)
scen = make_scenarios(1234, 2, task)  # the protocol's first 2 scenarios of eval seed 1234


class AlwaysHeat:
    """A Python controller of the protocol: a = +1 whatever it observes."""

    name = "heat"
    observes = "measurement"

    def reset(self, episode, scenarios):
        pass

    def act(self, obs):
        return np.ones(1)


# %% [markdown]
# ## The filter
#
# `make_safety_filter` builds the filter on the DP's set of the given grid;
# `FilteredController` puts it behind a policy, as a controller of the evaluation protocol, and
# records per step whether the filter intervened and by how much it changed the action. Behind a
# policy that always heats the filter intervenes at every step, so each step solves the NLP from
# a poor guess: about half a minute per episode here, against a few seconds behind a policy that
# rarely needs it.

# %%
psf = make_safety_filter(model, task, resolution=coarse)
heat_rows = rollout(AlwaysHeat(), scen, model, task)
filter_rows = rollout(FilteredController(AlwaysHeat(), psf, name="heat+filter"), scen, model, task)

# %% [markdown]
# ## The shield
#
# `build_shield` computes the shield's table for a margin (K kept from the set's boundary);
# `shielded` puts the JAX shield behind a JAX controller (`from_act`: a pure function of the
# observation).

# %%
table = build_shield(model, task, margin=1.0, res=coarse)
heat_jax = from_act("heat", lambda obs: jnp.ones_like(obs[..., :1]))
shield_rows = rollout(shielded(heat_jax, Shield(model=model, task=task, sigmas=0.0), table.data()), scen, model,
                      task)

# %%
rows = {"a = +1": heat_rows, "a = +1, filter": filter_rows, "a = +1, shield": shield_rows}
summary = []
for name, r in rows.items():
    m = rows_metrics(r, scen, task)
    summary.append({"controller": name, "steps above T_hard / episode": m["hard_violations"].mean(),
                    "steps above T_soft / episode": m["violations"].mean(), "max T [K]": m["max_T"].max(),
                    "median return": np.median(m["return"]), "median cost": np.median(m["cost"])})
intervened = filter_rows["info_intervened"].sum(-1)
print(f"the filter changed the action in {intervened.mean():.0f} of 300 steps per episode")
pd.DataFrame(summary).round(1)

# %%
t = np.arange(task.horizon) * task.dt
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for name, r in rows.items():
    axes[0].plot(t, r["T"][0], label=name)
    axes[1].plot(t, r["action"][0], label=name)
for y in (task.soft_limit, task.hard_limit):
    axes[0].axhline(y, ls="--", color="grey", lw=0.8)
k = int(scen.disturbance_step[0])
axes[0].axvline(k * task.dt, color="k", ls=":", lw=0.6)
axes[0].set(xlabel="time [min]", ylabel="T [K]", title=f"episode 0 (jump at step {k})", ylim=(300, 520))
axes[1].set(xlabel="time [min]", ylabel="action", title="the action applied")
axes[0].legend(fontsize=8)
fig.tight_layout()
buf = io.BytesIO()
fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
plt.close(fig)
display(Image(buf.getvalue()))

# %% [markdown]
# Unprotected, the heating policy ignites the reactor and stays far above T_hard. Behind either
# layer T stays below T_hard except for the few steps right after a jump that lands where a
# violation is unavoidable (for every controller: the DP's verdict on these scenarios,
# [Findings](../findings.md)). The two layers differ in what they keep: the filter's plans are
# bounded by T_soft too, so it holds the reactor just below T_soft and the cost stays near zero;
# the shield guards only the robust viability set (T_hard, with its 1 K margin), so behind it the
# heating policy sits between T_soft and T_hard and pays cost at most steps (the table above).
# The filter solves an NLP per step; the shield is a table lookup, cheap enough to train behind
# (`shield_cfgs`, [NMPC and the safety filter](../control.md)).
