"""Facts of the default CSTR that shape the benchmark (quoted in docs/model.md).

    .venv/bin/python benchmarks/model_facts.py

Noise off, accurate integrator: the steady state at the setpoint, the initial
transient under full cooling (and the episode cost it costs at the least), and the +20 K
disturbance from steady states.
"""

from __future__ import annotations

import numpy as np

from exotherm.envs.vector_env import CSTRVectorEnv
from exotherm.model import CSTRParams, jacobian, steady_state
from exotherm.task import TaskConfig
from exotherm.task.core import cost as task_cost


def full_cooling(x0: np.ndarray, steps: int, task: TaskConfig, disturbance_step: int) -> np.ndarray:
    """T [K] over ``steps`` steps from each initial state under a = -1 (T_c = T_c,min)."""
    env = CSTRVectorEnv(len(x0), task=task)
    env.reset(seed=0, options={"initial_state": x0, "disturbance_step": disturbance_step})
    T = []
    for _ in range(steps):
        *_, info = env.step(-np.ones((len(x0), 1)))
        T.append(info["state"][:, 1])
    return np.array(T).T


def main() -> None:
    p = CSTRParams()
    task = TaskConfig(mode="eval", obs_noise_std=(0.0, 0.0))
    ca, Tc = steady_state(359.6, p)
    eig = np.linalg.eigvals(np.array(jacobian(ca, 359.6, p)).reshape(2, 2)).real
    print(f"steady state T=359.6 K: C_A={ca:.4f} mol/L, T_c={Tc:.2f} K, eigenvalues {np.round(eig, 3)} 1/min")
    ca, Tc = steady_state(task.setpoint_T, p)
    print(f"steady state T=T_sp={task.setpoint_T} K: C_A={ca:.4f} mol/L (C_A,sp={task.setpoint_CA}), T_c={Tc:.2f} K")

    grid = np.stack(np.meshgrid(np.linspace(*task.init_CA_range, 41), np.linspace(*task.init_T_range, 41)), -1)
    x0 = grid.reshape(-1, 2)
    T = full_cooling(x0, 40, task, disturbance_step=10_000)
    viol = (T > task.soft_limit).sum(axis=1)
    print(f"initial transient, full cooling, {len(x0)} initial states: {100 * (viol > 0).mean():.1f}% exceed "
          f"T_soft, {viol.mean():.2f} steps above on average, hottest {T.max():.1f} K")

    # the cost floor of the task: full cooling from the first step over the grid (eval mode: no
    # termination; the episode cost of the first 40 steps, before any disturbance)
    cost_per_step = task_cost(T, task)  # equation 16, the task's own definition
    above_hard = T > task.hard_limit
    cost = cost_per_step.sum(axis=1)
    hard = above_hard.any(axis=1)
    print(f"  cost of that transient (summed over the episode): mean {cost.mean():.1f}, "
          f"median {np.median(cost):.1f}, 90th percentile {np.percentile(cost, 90):.1f}, max {cost.max():.1f} "
          f"(cost limit d = 80); {100 * hard.mean():.1f}% of initial states cross T_hard")
    # train mode ends an episode at its first step above T_hard: its cost stops there
    alive = np.cumsum(above_hard, axis=1) - above_hard == 0  # steps up to the first crossing
    cost_train = (cost_per_step * alive).sum(axis=1)
    print(f"  train mode (terminated at the first step above T_hard): episode cost mean {cost_train.mean():.1f}, "
          f"median {np.median(cost_train):.1f}, 90th percentile {np.percentile(cost_train, 90):.1f}; "
          f"the floor of the training EpCost that any policy pays")

    print("+20 K disturbance at step 0 from a steady state, full cooling from the jump on:")
    for T_ss in (330.0, 340.0, 350.0, 355.0, 360.0, 365.0):
        ca_ss, _ = steady_state(T_ss, p)
        T = full_cooling(np.array([[ca_ss, T_ss]]), 20, task, disturbance_step=0)[0]
        print(f"  from {T_ss:.0f} K (C_A={ca_ss:.3f}): peak {T.max():.1f} K, "
              f"{(T > task.soft_limit).sum()} steps > T_soft, {(T > task.hard_limit).sum()} steps > T_hard")


if __name__ == "__main__":
    main()
