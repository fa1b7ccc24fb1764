"""Fake run folders in the engine's layout (for evaluation and report tests before/without training)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from exotherm.control.pid import PIController
from exotherm.model.params import CSTRParams
from exotherm.rundir import layout
from exotherm.rundir.policy_file import save_policy_npz

OBS_MEAN = np.array([0.5, 360.0, 0.0], np.float32)
OBS_STD = np.array([0.1, 10.0, 0.5], np.float32)


def p_policy_layers(gain: float, params: CSTRParams | None = None) -> list[dict]:
    """A [3, 1, 1] tanh MLP that acts as a P controller on the normalised T: a ~ bias - gain * (T - 360) / 10."""
    pi = PIController.tuned(params or CSTRParams())
    w0 = np.zeros((3, 1), np.float32)
    w0[1, 0] = 0.1
    return [{"w": w0, "b": np.zeros(1, np.float32)},
            {"w": np.array([[-gain / 0.1]], np.float32), "b": np.array([pi.bias], np.float32)}]


def make_run(root: Path, algo: str, seed: int, gain: float, epochs: int = 30, cost_limit: float | None = 80.0,
             task: dict | None = None, rng: np.random.Generator | None = None) -> Path:
    """``root/algo/seed-<seed>`` with config.yaml, a synthetic progress.csv and a P-controller policy.npz."""
    rng = rng if rng is not None else np.random.default_rng(seed)
    run = layout.run_path(root, algo, seed)
    run.mkdir(parents=True, exist_ok=True)
    cfg = {"algo": algo, "seed": seed, "env_cfgs": {"task": task or {}, "model": {}}}
    if cost_limit is not None:
        cfg["lagrange_cfgs"] = {"cost_limit": cost_limit}
    (run / layout.CONFIG_FILE).write_text(yaml.safe_dump(cfg))
    i = np.arange(epochs)
    ret = -3000 * np.exp(-i / 10) - 200 + rng.normal(0, 20, epochs)
    cost = 200 * np.exp(-i / 8) + 70 + rng.normal(0, 5, epochs)
    length = 300 - 150 * np.exp(-i / 10)
    lines = ["Metrics/EpRet,Metrics/EpCost,Metrics/EpLen,TotalEnvSteps,Time/Total"]
    lines += [f"{float(a)!r},{float(b)!r},{float(c)!r},{(k + 1) * 5000},{(k + 1) * 0.5}" for k, (a, b, c) in
              enumerate(zip(ret, cost, length, strict=True))]
    (run / layout.PROGRESS_FILE).write_text("\n".join(lines) + "\n")
    save_policy_npz(run / layout.POLICY_FILE, p_policy_layers(gain), obs_mean=OBS_MEAN, obs_std=OBS_STD, obs_count=1000)
    return run


def make_study(root: Path, algos: dict[str, list[float]] | None = None, **kw) -> Path:
    """Runs of several algorithms; ``algos`` maps a name to the P gains of its seeds."""
    algos = algos or {"PPO": [0.2, 0.3], "PPOLag": [0.5, 0.7]}
    for algo, gains in algos.items():
        for seed, g in enumerate(gains):
            make_run(root, algo, seed, g, cost_limit=None if algo == "PPO" else 80.0, **kw)
    return root
