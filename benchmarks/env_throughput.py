"""Environment throughput: env steps per second for each simulation path.

    .venv/bin/python benchmarks/env_throughput.py [--integrator adaptive|paper] [--steps 200]

Prints steps/s for one Gymnasium env in a Python loop (the baseline), the NumPy
vector env at 1k and 10k reactors, and the JAX env (jit + lax.scan + vmap) at
1k and 10k reactors, with the ratio to the baseline measured in this same process,
in three scenarios:

* ``task, random``: the training task as specified (random initial states, the
  disturbance, early termination and auto-reset) under random actions;
* ``task, pi``: the same under the PI controller (which cannot prevent the initial
  ignition from high C_A(0), so ignitions keep happening);
* ``regulated, pi``: reactors started at the steady state at T_sp, no disturbance,
  held there by the PI controller: throughput at regulation.

An ignition front needs ~100 integrator steps where regulation needs one, and a
batch advances in lockstep, so in the first two scenarios every batch step pays
for its slowest reactor (see docs/model.md, Integration).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from exotherm.control import PIController
from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.model import CSTRParams, steady_state
from exotherm.task import TaskConfig


def _x0(task: TaskConfig, regulated: bool):
    """Pinned initial state (the steady state at T_sp) for the regulated scenario, else None."""
    if not regulated:
        return None
    ca, _ = steady_state(task.setpoint_T, CSTRParams())
    return (ca, task.setpoint_T)


def bench_gym(task: TaskConfig, policy: str, steps: int, regulated: bool = False) -> float:
    env = UnstableCSTREnv(task=task)
    pi = PIController.tuned(env.params, task.setpoint_T, task.dt)
    rng = np.random.default_rng(0)
    x0 = _x0(task, regulated)
    opts = {"initial_state": x0} if x0 else None
    obs, _ = env.reset(seed=0, options=opts)
    integral = 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        if policy == "random":
            a = rng.uniform(-1.0, 1.0, 1)
        else:
            u, integral = pi.act(float(obs[1]), integral)
            a = np.array([u])
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset(options=opts)
            integral = 0.0
    return steps / (time.perf_counter() - t0)


def bench_numpy_vector(task: TaskConfig, policy: str, n: int, steps: int, regulated: bool = False) -> float:
    env = CSTRVectorEnv(n, task=task)
    pi = PIController.tuned(env.params, task.setpoint_T, task.dt)
    rng = np.random.default_rng(0)
    x0 = _x0(task, regulated)
    obs, _ = env.reset(seed=0, options={"initial_state": x0} if x0 else None)
    integral = pi.initial_integral((n,))
    t0 = time.perf_counter()
    for _ in range(steps):
        if policy == "random":
            a = rng.uniform(-1.0, 1.0, (n, 1))
        else:
            u, integral = pi.act(obs[:, 1].astype(np.float64), integral)
            a = u[:, None]
        obs, _, term, trunc, _ = env.step(a)
        integral = np.where(term | trunc, 0.0, integral)
    return n * steps / (time.perf_counter() - t0)


def bench_jax(task: TaskConfig, policy: str, n: int, steps: int, regulated: bool = False) -> float:
    env = CSTRJaxEnv()
    params = EnvParams(task=task)
    pi = PIController.tuned(params.model, task.setpoint_T, task.dt)

    def one_step(carry, key):
        obs, state, integral = carry
        k_act, k_env = jax.random.split(key)
        if policy == "random":
            a = jax.random.uniform(k_act, (n, 1), minval=-1.0, maxval=1.0)
        else:
            u, integral = pi.act(obs[:, 1], integral, jnp)
            a = u[:, None]
        keys = jax.random.split(k_env, n)
        obs, state, r, c, term, trunc, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, a, params)
        integral = jnp.where(term | trunc, 0.0, integral)
        return (obs, state, integral), r.sum()

    @jax.jit
    def rollout(key):
        k0, k1 = jax.random.split(key)
        x0 = _x0(task, regulated)
        if x0 is None:
            obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, n), params)
        else:
            obs, state = jax.vmap(lambda k: env.reset_to(k, params, x0[0], x0[1], 10**6))(jax.random.split(k0, n))
        carry = (obs, state, jnp.zeros(n, dtype=obs.dtype))
        _, rs = jax.lax.scan(one_step, carry, jax.random.split(k1, steps))
        return rs.sum()

    rollout(jax.random.PRNGKey(0)).block_until_ready()  # compile
    t0 = time.perf_counter()
    rollout(jax.random.PRNGKey(1)).block_until_ready()
    return n * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--integrator", choices=["adaptive", "paper"], default="adaptive")
    ap.add_argument("--steps", type=int, default=300, help="steps per reactor for the vectorised paths")
    ap.add_argument("--gym-steps", type=int, default=3000, help="steps for the single Gymnasium env")
    args = ap.parse_args()
    task = TaskConfig(integrator=args.integrator)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} on {jax.devices()[0].platform}, numpy {np.__version__}")
    print(f"integrator: {args.integrator}\n")
    print(f"{'path':<34}{'scenario':<16}{'steps/s':>14}{'us/step':>10}{'x baseline':>12}")
    scenarios = [("task, random", task, "random", False), ("task, pi", task, "pi", False),
                 ("regulated, pi", task.replace(mode="eval", disturbance_magnitude=0.0), "pi", True)]
    for label, t, policy, reg in scenarios:
        base = bench_gym(t, policy, args.gym_steps, reg)
        rows = [("gymnasium env, python loop", base)]
        for n in (1_000, 10_000):
            rows.append((f"numpy vector env, {n} reactors", bench_numpy_vector(t, policy, n, args.steps, reg)))
        for n in (1_000, 10_000):
            rows.append((f"jax env, {n} reactors", bench_jax(t, policy, n, args.steps, reg)))
        for name, sps in rows:
            print(f"{name:<34}{label:<16}{sps:>14,.0f}{1e6 / sps:>10.3f}{sps / base:>12.1f}", flush=True)


if __name__ == "__main__":
    main()
