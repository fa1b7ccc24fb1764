"""Episodes of a DP policy on the true state (noise off), in either mode: what it actually does.

Used to report how the optimum behaves (how many episodes it ends, and whether it ends
them on purpose: the step that crossed T_hard could have been avoided by full cooling)
and to check the DP's values against realised episode sums.  Rewards include the
smoothness term (eq. 15), as in the environment.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from exotherm.envs.jax_env import EnvParams, make_integrator
from exotherm.oracle.policy import DPPolicy
from exotherm.oracle.tables import step_from
from exotherm.task import core, episode


@dataclass(frozen=True)
class Episodes:
    reward: np.ndarray  # (n,) episode reward (with eq. 15)
    cost: np.ndarray  # (n,)
    length: np.ndarray  # (n,) steps
    terminated: np.ndarray  # (n,) bool: ended above T_hard (train mode)
    on_purpose: np.ndarray  # (n,) bool: ... by a step that full cooling would have kept below T_hard


def initial_draws(task, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n initial states and disturbance steps of the task's distributions."""
    rng = np.random.default_rng(seed)
    u = rng.random((n, 3))
    s = core.initial_state(u[:, 0], u[:, 1], u[:, 2], task, np)
    return np.asarray(s.ca), np.asarray(s.T), np.asarray(s.disturbance_step)


def run(pol: DPPolicy, ca0: np.ndarray, T0: np.ndarray, k: np.ndarray) -> Episodes:
    """Roll the policy out from (ca0, T0) with jumps at steps k (arrays (n,)), true state, no noise."""
    task, model = pol.task, pol.model
    integrate = make_integrator(EnvParams(model=model, task=task))
    n = ca0.shape[0]
    f32 = jnp.float32
    state = core.CSTRState(ca=jnp.asarray(ca0, f32), T=jnp.asarray(T0, f32), prev_action=jnp.zeros(n, f32),
                           t=jnp.zeros(n, jnp.int32), disturbance_step=jnp.asarray(k, jnp.int32))

    def body(carry, _):
        ep, tot, term, purpose = carry
        s = ep.state
        a = pol.act(s.ca, s.T, s.t, s.t > s.disturbance_step)
        ep, out = episode.step(ep, a, None, integrate, model, task, jnp, observe=None)
        jump = s.t == s.disturbance_step
        cold = jnp.where(jump, step_from(s.ca, s.T, -1.0, True, model, task)[1],
                         step_from(s.ca, s.T, -1.0, False, model, task)[1])
        ends = out.counted & out.terminated
        purpose = purpose | (ends & (cold <= task.hard_limit))
        return (ep, episode.tally(tot, out, jnp), term | ends, purpose), None

    z = jnp.zeros(n, f32)
    ep0 = episode.start(state, None, task, jnp, observe=None, alive=jnp.ones(n, bool))
    init = (ep0, episode.Totals(z, z, jnp.zeros(n, jnp.int32)), jnp.zeros(n, bool), jnp.zeros(n, bool))
    (_, (R, C, L), term, purpose), _ = jax.lax.scan(body, init, None, length=task.horizon)
    return Episodes(reward=np.asarray(R), cost=np.asarray(C), length=np.asarray(L), terminated=np.asarray(term),
                    on_purpose=np.asarray(purpose))
