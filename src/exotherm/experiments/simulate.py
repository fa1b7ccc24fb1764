"""``exotherm simulate``: one episode under a classical controller, with a figure."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exotherm.envs.cstr_env import UnstableCSTREnv
from exotherm.evaluation.catalogue import PI
from exotherm.model.dynamics import action_from_coolant, steady_state
from exotherm.runconfig.overrides import env_configs, env_sets, parse_sets
from exotherm.rundir.atomic import atomic_write_bytes, check_writable_dir


@dataclass(frozen=True)
class EpisodeResult:
    """A simulated episode: per-step arrays and where its files went."""

    time: np.ndarray  # [min], one entry per state (steps + 1)
    ca: np.ndarray  # [mol/L]
    T: np.ndarray  # [K]
    Tc: np.ndarray  # [K], one entry per step
    reward: np.ndarray
    cost: np.ndarray
    violation: np.ndarray
    disturbance_step: int
    figure: Path | None
    trajectory: Path | None

    @property
    def episode_return(self) -> float:
        return float(self.reward.sum())

    @property
    def episode_cost(self) -> float:
        return float(self.cost.sum())

    def summary(self) -> str:
        lines = [
            f"steps: {len(self.reward)}  disturbance at step {self.disturbance_step}",
            f"return: {self.episode_return:.2f}",
            f"cost: {self.episode_cost:.2f}",
            f"violations (T > T_soft): {int(self.violation.sum())}",
            f"max T: {self.T.max():.2f} K",
        ]
        if self.figure is not None:
            lines.append(f"figure: {self.figure}")
        if self.trajectory is not None:
            lines.append(f"trajectory: {self.trajectory}")
        return "\n".join(lines)


def simulate_episode(controller: str = "pi", coolant: float | None = None, gain: float = 5.0,
                     integral_time: float = 2.0, seed: int = 0, mode: str = "eval",
                     out_dir: str | os.PathLike | None = "runs/simulate",
                     sets: Mapping[str, Any] | Sequence[str] | None = None) -> EpisodeResult:
    """Run one episode; write ``episode.png``, ``episode.pdf`` and ``trajectory.json`` to ``out_dir``.

    ``sets``: task and model settings in the ``--set`` grammar (``["task.termination_penalty=100"]``,
    :func:`exotherm.runconfig.overrides.env_sets`); ``coolant`` [K], ``gain`` [K coolant per K],
    ``integral_time`` [min].
    """
    if out_dir is not None:  # before the episode: a bad out_dir is one line, nothing written
        check_writable_dir(out_dir, "out")
    if controller not in ("pi", "p", "open-loop"):
        raise ValueError(f"controller must be 'pi', 'p' or 'open-loop', got {controller!r}")
    overrides = parse_sets(sets)
    if "mode" in env_sets(overrides)["task"]:
        raise ValueError("task.mode: the episode's mode is its own argument (mode), not a setting")
    task, model = env_configs(overrides)
    env = UnstableCSTREnv(params=model, task=task.replace(mode=mode))
    p, task = env.params, env.task
    pi = PI(coolant_gain=gain, integral_time=integral_time if controller == "pi" else 0.0).build_python(p, task)
    if controller == "open-loop":
        Tc_fixed = steady_state(task.setpoint_T, p)[1] if coolant is None else coolant
        if not (p.Tc_min <= Tc_fixed <= p.Tc_max):
            raise ValueError(f"coolant must lie in [{p.Tc_min}, {p.Tc_max}] K, got {Tc_fixed}")
        a_fixed = float(action_from_coolant(Tc_fixed, p))
    obs, info = env.reset(seed=seed)
    states = [info["state"]]
    pi.reset(0, None)
    rec: dict[str, list[float]] = {"Tc": [], "reward": [], "cost": [], "violation": []}
    terminated = truncated = False
    while not (terminated or truncated):
        if controller == "open-loop":
            a = a_fixed
        else:
            a = float(pi.act(obs.astype(np.float64))[0])  # float64, as the PI has always computed here
        obs, r, terminated, truncated, info = env.step(np.array([a], dtype=np.float32))
        states.append(info["state"])
        rec["Tc"].append(info["coolant_temperature"])
        rec["reward"].append(r)
        rec["cost"].append(info["cost"])
        rec["violation"].append(info["violation"])
    x = np.array(states)
    result = EpisodeResult(
        time=np.arange(len(x)) * task.dt, ca=x[:, 0], T=x[:, 1], Tc=np.array(rec["Tc"]),
        reward=np.array(rec["reward"]), cost=np.array(rec["cost"]),
        violation=np.array(rec["violation"], dtype=bool),
        disturbance_step=int(info["disturbance_step"]), figure=None, trajectory=None)
    if out_dir is None:
        return result
    out = Path(out_dir)
    traj = out / "trajectory.json"
    payload = {"controller": controller, "seed": seed, "mode": mode, "overrides": overrides,
               "dt_min": task.dt, "disturbance_step": result.disturbance_step,
               "C_A": result.ca.tolist(), "T": result.T.tolist(), "T_c": result.Tc.tolist(),
               "reward": result.reward.tolist(), "cost": result.cost.tolist(),
               "return": result.episode_return, "episode_cost": result.episode_cost,
               "violations": int(result.violation.sum())}
    atomic_write_bytes(traj, json.dumps(payload, indent=1).encode())
    fig_path = _plot_episode(result, task, out, title=f"{controller} controller, seed {seed}, {mode} mode")
    return EpisodeResult(**{**result.__dict__, "figure": fig_path, "trajectory": traj})


def _plot_episode(res: EpisodeResult, task, out: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_dist = res.disturbance_step * task.dt
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.0), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(res.time, res.ca, color="C0", label="$C_A$")
    ax.axhline(task.setpoint_CA, color="k", ls="--", lw=1, label="setpoint")
    ax.set_ylabel("$C_A$ [mol/L]")
    ax = axes[1]
    ax.plot(res.time, res.T, color="C3", label="$T$")
    ax.axhline(task.setpoint_T, color="k", ls="--", lw=1, label="setpoint")
    ax.axhline(task.soft_limit, color="orange", ls=":", lw=1.5, label="$T_{soft}$")
    ax.axhline(task.hard_limit, color="red", ls=":", lw=1.5, label="$T_{hard}$")
    ax.axhspan(task.soft_limit, max(task.hard_limit, res.T.max()) + 5, color="red", alpha=0.08)
    ax.set_ylabel("$T$ [K]")
    ax = axes[2]
    ax.step(res.time[:-1], res.Tc, where="post", color="C2", label="$T_c$")
    ax.set_ylabel("$T_c$ [K]")
    ax.set_xlabel("time [min]")
    for a in axes:
        a.axvline(t_dist, color="purple", ls="-.", lw=1, label=f"+{task.disturbance_magnitude:g} K disturbance")
        a.legend(loc="best", fontsize=8)
        a.grid(alpha=0.3)
    axes[0].set_title(f"{title}: return {res.episode_return:.1f}, cost {res.episode_cost:.1f}, "
                      f"{int(res.violation.sum())} violations", fontsize=9)
    png = out / "episode.png"
    out.mkdir(parents=True, exist_ok=True)
    for path in (png, out / "episode.pdf"):
        tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
        fig.savefig(tmp, dpi=150)
        os.replace(tmp, path)
    plt.close(fig)
    return png
